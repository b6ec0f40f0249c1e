//! `uf2 --family rp2350|rp2040 IN.elf OUT.uf2`: convert a firmware ELF into a UF2 image.
//!
//! Prints one line: the output path, family, flash range, block count and file size.
//! Exits 2 on a usage error, 1 on a conversion error (message on stderr).

use std::path::PathBuf;
use std::process::ExitCode;

use uf2::{elf_to_uf2, Family};

const USAGE: &str = "usage: uf2 --family rp2350|rp2040 IN.elf OUT.uf2";

struct Args {
    family: Family,
    input: PathBuf,
    output: PathBuf,
}

fn parse_args() -> Result<Args, String> {
    let mut family = None;
    let mut paths = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--family" => {
                let name = args.next().ok_or("--family needs a value")?;
                family = Some(Family::from_name(&name).ok_or(format!("unknown family {name:?}"))?);
            }
            "-h" | "--help" => return Err(String::new()),
            _ if arg.starts_with('-') => return Err(format!("unknown option {arg:?}")),
            _ => paths.push(PathBuf::from(arg)),
        }
    }
    let family = family.ok_or("--family is required")?;
    let [input, output]: [PathBuf; 2] = paths
        .try_into()
        .map_err(|_| "expected IN.elf and OUT.uf2")?;
    Ok(Args {
        family,
        input,
        output,
    })
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(args) => args,
        Err(message) => {
            if !message.is_empty() {
                eprintln!("uf2: {message}");
            }
            eprintln!("{USAGE}");
            return ExitCode::from(2);
        }
    };
    let elf = match std::fs::read(&args.input) {
        Ok(bytes) => bytes,
        Err(error) => {
            eprintln!("uf2: cannot read {}: {error}", args.input.display());
            return ExitCode::FAILURE;
        }
    };
    let (image, uf2) = match elf_to_uf2(&elf, args.family) {
        Ok(converted) => converted,
        Err(error) => {
            eprintln!("uf2: {}: {error}", args.input.display());
            return ExitCode::FAILURE;
        }
    };
    if let Err(error) = std::fs::write(&args.output, &uf2) {
        eprintln!("uf2: cannot write {}: {error}", args.output.display());
        return ExitCode::FAILURE;
    }
    println!(
        "{}: {} flash {:#010x}..{:#010x} ({} bytes), {} blocks, {} bytes",
        args.output.display(),
        args.family.name(),
        image.start_address(),
        image.end_address(),
        image.end_address() - image.start_address(),
        image.pages.len(),
        uf2.len()
    );
    ExitCode::SUCCESS
}
