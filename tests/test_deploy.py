"""deploy/: the systemd unit, the udev rules, the default config and install.sh, checked with the real tools.

install.sh runs for real (useradd --root, a venv, pip, systemctl --root) into a throwaway root in a tmp
dir; the live system's users, systemd and udev are never touched. To stay fast it makes the venv from this
interpreter with `--no-deps --no-build-isolation` (the sipose wheel is built by this venv's setuptools),
and the installed `sipose` borrows this venv's dependencies through PYTHONPATH when it runs.

The unit is checked with `systemd-analyze verify` on a copy whose only change is ExecStart, pointed at the
console script installed in the throwaway root: verify needs the binary to exist, `--root` would also need
the whole systemd target tree in that root, and installing into the live /opt is out of the question.
The udev rules are checked by the real udev (`udevadm test`, systemd 252 has no `udevadm verify`) on a
fake sysfs with the pods and the camera, inside a private mount namespace, so that the device nodes it
changes are files in a tmp dir. Tools: systemd-analyze (apt: systemd), udevadm (apt: udev), useradd
(passwd), unshare and mount (util-linux, mount); install.sh and the udev run need root.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import stat
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

from edge.cli_run import RunConfig
from edge.pods.protocol import POD_USB_PID, POD_USB_VID

REPO = Path(__file__).resolve().parent.parent
DEPLOY = REPO / "deploy"
INSTALL = DEPLOY / "install.sh"
# The test's fast install: no dependency downloads, no isolated build environment.
FAST = ["--python", sys.executable, "--system-site-packages", "--no-deps", "--no-build-isolation"]
SERVICE_KEYS = {"recordings", "status_address", "reuse_calibration"}
OAKD_VID = "03e7"

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="install.sh needs root (useradd --root chroots)")


def _tool(name: str, package: str) -> str:
    path = shutil.which(name)
    assert path, f"{name} not found: apt-get install {package}"
    return path


# --- the throwaway root ---------------------------------------------------------------------------------


def _fresh_root(root: Path) -> Path:
    """A minimal Debian-like root: the account files (with the backups and lock a real one has), the
    system folders the installer writes into, /usr/sbin/nologin, and /srv/sd for a card's mount point."""
    for folder in (
        "etc/systemd/system",
        "etc/udev/rules.d",
        "etc/default",
        "opt",
        "var/lib",
        "usr/sbin",
        "srv/sd",
    ):
        (root / folder).mkdir(parents=True, exist_ok=True)
    accounts = {
        "passwd": "root:x:0:0:root:/root:/bin/bash\n",
        "group": "root:x:0:\n",
        "shadow": "root:*:19000:0:99999:7:::\n",
        "gshadow": "root:*::\n",
    }
    for name, text in accounts.items():
        for suffix in ("", "-"):
            (root / "etc" / f"{name}{suffix}").write_text(text)
    (root / "etc/.pwd.lock").touch()
    nologin = root / "usr/sbin/nologin"
    nologin.write_text("#!/bin/sh\nexit 1\n")
    nologin.chmod(0o755)
    return root


def _listing(root: Path) -> list[str]:
    """Every path below root, with its type (and a link's target)."""
    out = []
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if path.is_symlink():
            out.append(f"{rel} -> {os.readlink(path)}")
        else:
            out.append(f"{rel}{'/' if path.is_dir() else ''}")
    return out


def _accounts(root: Path) -> dict[str, str]:
    return {name: (root / "etc" / name).read_text() for name in ("passwd", "group", "shadow", "gshadow")}


def _live_accounts_digest() -> str:
    digest = hashlib.sha256()
    for name in ("passwd", "group", "shadow", "gshadow"):
        path = Path("/etc") / name
        if path.exists():
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _install(root: Path, *args: str) -> str:
    result = subprocess.run(
        ["sh", str(INSTALL), "--root", str(root), *args],
        capture_output=True,
        text=True,
        timeout=240,
        env={**os.environ, "PIP_NO_INDEX": "1"},  # the test must not reach a package index
    )
    assert result.returncode == 0, f"install.sh {' '.join(args)} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout


def _ids(root: Path, name: str = "sipose") -> tuple[int, int]:
    accounts = _accounts(root)
    uid = next(
        int(line.split(":")[2]) for line in accounts["passwd"].splitlines() if line.startswith(f"{name}:")
    )
    gid = next(
        int(line.split(":")[2]) for line in accounts["group"].splitlines() if line.startswith(f"{name}:")
    )
    return uid, gid


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, list[str], dict[str, str]]:
    """One install shared by the tests below (they run in file order; the last ones uninstall it)."""
    _tool("useradd", "passwd")
    root = _fresh_root(tmp_path_factory.mktemp("root"))
    before, accounts = _listing(root), _accounts(root)
    live = _live_accounts_digest()
    _install(root, *FAST)
    assert _live_accounts_digest() == live, "the live system's accounts changed"
    return root, before, accounts


# --- the unit -------------------------------------------------------------------------------------------


def _directives(unit_text: str) -> list[tuple[str, str, str]]:
    """(section, key, value) for each directive; also checks each one has its own comment line above."""
    section, previous, out = "", "", []
    for number, line in enumerate(unit_text.splitlines(), 1):
        if line.startswith("["):
            section = line.strip("[]")
        elif line and not line.startswith("#"):
            key, _, value = line.partition("=")
            assert previous.startswith("#"), f"sipose.service:{number} {key}= has no comment saying why"
            out.append((section, key, value))
        previous = line
    return out


def test_unit_says_what_the_service_needs() -> None:
    directives = _directives((DEPLOY / "sipose.service").read_text())
    single = {key: value for _, key, value in directives if key != "DeviceAllow"}
    expected = {
        "Type": "notify",
        "NotifyAccess": "main",
        "WatchdogSec": "10",
        "Restart": "on-failure",
        "RestartSec": "2",
        "User": "sipose",
        "Group": "sipose",
        "ExecStart": "/opt/sipose/venv/bin/sipose service --config /etc/sipose/config.json",
        "EnvironmentFile": "-/etc/default/sipose",
        "StateDirectory": "sipose",
        "StandardOutput": "journal",
        "ProtectSystem": "strict",
        "ReadWritePaths": "-/var/lib/sipose/recordings",
        "NoNewPrivileges": "yes",
        "PrivateTmp": "yes",
        "ProtectHome": "yes",
        "RestrictAddressFamilies": "AF_UNIX AF_INET AF_INET6 AF_NETLINK",
        "MemoryDenyWriteExecute": "no",
        "DevicePolicy": "closed",
        "WantedBy": "multi-user.target",
    }
    assert {key: single.get(key) for key in expected} == expected
    device_allow = sorted(value for _, key, value in directives if key == "DeviceAllow")
    assert device_allow == ["char-hidraw rw", "char-ttyACM rw", "char-usb_device rw"]
    assert "PrivateDevices" not in single  # it would hide /dev/hidraw*


def _verify(unit: Path) -> subprocess.CompletedProcess:
    analyze = _tool("systemd-analyze", "systemd")
    return subprocess.run(
        [analyze, "verify", "--man=no", str(unit)], capture_output=True, text=True, timeout=60
    )


@needs_root
def test_systemd_analyze_verifies_the_unit(installed, tmp_path: Path) -> None:
    root, _, _ = installed
    installed_unit = root / "etc/systemd/system/sipose.service"
    assert installed_unit.read_bytes() == (DEPLOY / "sipose.service").read_bytes()
    text = installed_unit.read_text()
    exec_start = "ExecStart=/opt/sipose/venv/bin/sipose "
    assert text.count(exec_start) == 1
    # As shipped, this machine has no /opt/sipose: verify must say so (the check is live) ...
    (tmp_path / "shipped").mkdir()
    shipped = tmp_path / "shipped" / "sipose.service"
    shipped.write_text(text)
    refused = _verify(shipped)
    assert refused.returncode != 0 and "/opt/sipose/venv/bin/sipose" in refused.stderr
    # ... and with ExecStart on the console script the installer made, nothing at all to report.
    unit = tmp_path / "sipose.service"
    unit.write_text(text.replace(exec_start, f"ExecStart={root}/opt/sipose/venv/bin/sipose "))
    result = _verify(unit)
    assert result.returncode == 0 and result.stdout + result.stderr == "", result.stdout + result.stderr


# --- the udev rules -------------------------------------------------------------------------------------

TOKEN = re.compile(
    r'\s*(?P<key>[A-Z_]+)(?:\{(?P<attr>[^}]+)\})?(?P<op>==|!=|\+=|:=|=)"(?P<value>[^"]*)"\s*(,|$)'
)
MATCH_KEYS = {"SUBSYSTEM", "ATTR", "ATTRS", "ENV"}


def _rules(text: str) -> list[list[tuple[str, str | None, str, str]]]:
    """Each rule as (key, attr, op, value) tokens; every line must be consumed by well-formed tokens."""
    rules = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens, pos = [], 0
        while pos < len(line):
            m = TOKEN.match(line, pos)
            assert m, f"99-sipose.rules:{number}: cannot parse from column {pos + 1}: {line[pos:]!r}"
            tokens.append((m["key"], m["attr"], m["op"], m["value"]))
            pos = m.end()
        rules.append(tokens)
    return rules


def test_udev_rules_grant_the_pods_and_the_camera_and_nothing_else() -> None:
    rules = _rules((DEPLOY / "99-sipose.rules").read_text())
    vid, pid = f"{POD_USB_VID:04x}", f"{POD_USB_PID:04x}"
    subsystems = []
    for tokens in rules:
        matches = {(k, a): v for k, a, op, v in tokens if op == "=="}
        assigns = {(k, a): v for k, a, op, v in tokens if op != "=="}
        assert {k for k, _ in matches} <= MATCH_KEYS
        assert assigns.pop(("GROUP", None)) == "sipose" and assigns.pop(("MODE", None)) == "0660"
        assert set(assigns) <= {("ENV", "ID_MM_DEVICE_IGNORE")}  # no OWNER, TAG, RUN, SYMLINK ...
        vendor = matches.get(("ATTRS", "idVendor"), matches.get(("ATTR", "idVendor")))
        if vendor == vid:
            assert matches[("ATTRS", "idProduct")] == pid
        else:
            assert vendor == OAKD_VID and matches[("ENV", "DEVTYPE")] == "usb_device"
        subsystems.append((matches[("SUBSYSTEM", None)], vendor))
    assert sorted(subsystems) == sorted([("hidraw", vid), ("tty", vid), ("usb", OAKD_VID)])
    udevadm = shutil.which("udevadm")
    if udevadm and subprocess.run([udevadm, "verify", "--help"], capture_output=True).returncode == 0:
        # systemd >= 254 has a linter (Debian 12 and Ubuntu 22.04 do not; the udevadm test below runs there).
        result = subprocess.run(
            [udevadm, "verify", "--resolve-names=never", str(DEPLOY / "99-sipose.rules")],
            capture_output=True,
            text=True,
        )
        assert result.returncode == 0, result.stdout + result.stderr


def _unshare_works() -> bool:
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        return False
    return subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


# (name, parent usb device "VID:PID" (its own node too), child node: (subsystem, kernel name, major, minor))
USB_DEVICES = {
    "pod_hid": ("1209:000a", ("hidraw", "hidraw0", 241, 0)),
    "pod_serial": ("1209:000a", ("tty", "ttyACM0", 166, 0)),
    "oakd": ("03e7:f63b", None),
    "oakd_bootloader": ("03e7:2485", None),
    "other_hid": ("046d:c52b", ("hidraw", "hidraw1", 241, 1)),
    "other_serial": ("0403:6001", ("tty", "ttyUSB0", 188, 0)),
}
GRANTED = {"pod_hid/hidraw0", "pod_serial/ttyACM0", "oakd/usb", "oakd_bootloader/usb"}


def _fake_sysfs(base: Path) -> dict[str, tuple[str, Path]]:
    """A sysfs tree with USB_DEVICES under base/sys and their nodes (root:root 0600) under base/dev.
    Returns name -> (syspath as seen inside the namespace, node path here)."""
    sys_dir, dev_dir = base / "sys", base / "dev"
    for d in ("bus/usb", "class/hidraw", "class/tty"):
        (sys_dir / d).mkdir(parents=True)
    dev_dir.mkdir()
    os.mknod(
        dev_dir / "null", stat.S_IFCHR | 0o666, os.makedev(1, 3)
    )  # the real null device, for udev's children
    out: dict[str, tuple[str, Path]] = {}
    for index, (name, (vid_pid, child)) in enumerate(USB_DEVICES.items(), 2):
        vid, pid = vid_pid.split(":")
        rel = f"devices/pci0000:00/0000:00:14.0/usb1/1-{index}"
        usb = sys_dir / rel
        usb.mkdir(parents=True)
        (usb / "subsystem").symlink_to(os.path.relpath(sys_dir / "bus/usb", usb))
        (usb / "idVendor").write_text(f"{vid}\n")
        (usb / "idProduct").write_text(f"{pid}\n")
        node = f"bus/usb/001/{index:03d}"
        (usb / "uevent").write_text(f"MAJOR=189\nMINOR={index}\nDEVNAME={node}\nDEVTYPE=usb_device\n")
        (usb / "dev").write_text(f"189:{index}\n")
        (dev_dir / "bus/usb/001").mkdir(parents=True, exist_ok=True)
        os.mknod(dev_dir / node, stat.S_IFCHR | 0o600, os.makedev(189, index))
        out[f"{name}/usb"] = (f"/sys/{rel}", dev_dir / node)
        if child is None:
            continue
        subsystem, kernel, major, minor = child
        iface = f"{rel}/1-{index}:1.0"
        child_dir = sys_dir / iface / subsystem / kernel
        child_dir.mkdir(parents=True)
        (child_dir / "subsystem").symlink_to(os.path.relpath(sys_dir / "class" / subsystem, child_dir))
        (child_dir / "uevent").write_text(f"MAJOR={major}\nMINOR={minor}\nDEVNAME={kernel}\n")
        (child_dir / "dev").write_text(f"{major}:{minor}\n")
        os.mknod(dev_dir / kernel, stat.S_IFCHR | 0o600, os.makedev(major, minor))
        out[f"{name}/{kernel}"] = (f"/sys/{iface}/{subsystem}/{kernel}", dev_dir / kernel)
    return out


def _udevadm_test(base: Path, rules_dir: Path, root: Path, syspaths: list[str]) -> list[str]:
    """`udevadm test` on each syspath inside a private mount namespace: the fake sysfs and /dev, an empty
    /run, our rules dir and the throwaway root's accounts (so group sipose resolves). Outputs in order."""
    udevadm = _tool("udevadm", "udev")
    script = ["set -e"]
    for src, dst in [
        (base / "sys", "/sys"),
        (base / "dev", "/dev"),
        (rules_dir, "/etc/udev/rules.d"),
        (root / "etc/group", "/etc/group"),
        (root / "etc/passwd", "/etc/passwd"),
    ]:
        script.append(f"mount --bind '{src}' '{dst}'")
    script.append("mount -t tmpfs tmpfs /run")
    for i, syspath in enumerate(syspaths):
        script.append(f"{udevadm} test --action=add '{syspath}' > '{base}/out.{i}' 2>&1")
    env = {**os.environ, "SYSTEMD_DEVICE_VERIFY_SYSFS": "0", "SYSTEMD_LOG_COLOR": "0"}
    result = subprocess.run(
        ["unshare", "-m", "--propagation", "private", "sh", "-c", "\n".join(script)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return [(base / f"out.{i}").read_text() for i in range(len(syspaths))]


def _rule_diagnostics(output: str, rules_name: str) -> list[str]:
    """Lines where udev complains about the file while reading it (applied rules start with 'devname: ')."""
    return [
        line
        for line in output.splitlines()
        if rules_name in line and not line.startswith("Reading rules file:") and not re.match(r"^\S+: ", line)
    ]


@needs_root
@pytest.mark.skipif(not _unshare_works(), reason="needs root and `unshare -m` (a private mount namespace)")
def test_udev_applies_the_rules_to_the_pods_and_the_camera_only(installed, tmp_path: Path) -> None:
    root, _, _ = installed
    _, sipose_gid = _ids(root)
    rules_dir = tmp_path / "rules"
    rules_dir.mkdir()
    shutil.copy(root / "etc/udev/rules.d/99-sipose.rules", rules_dir)
    # A broken copy must be flagged, or a clean report would prove nothing.
    broken = (DEPLOY / "99-sipose.rules").read_text().replace('GROUP="sipose"', 'GROUP=="sipose"', 1)
    (rules_dir / "98-broken.rules").write_text(broken)
    devices = _fake_sysfs(tmp_path)
    names = sorted(devices)
    outputs = _udevadm_test(tmp_path, rules_dir, root, [devices[n][0] for n in names])

    assert "Reading rules file: /etc/udev/rules.d/99-sipose.rules" in outputs[0]
    assert _rule_diagnostics(outputs[0], "98-broken.rules"), "udev did not flag the broken copy"
    assert _rule_diagnostics(outputs[0], "99-sipose.rules") == []
    for name, output in zip(names, outputs, strict=True):
        node = devices[name][1].stat()
        if name in GRANTED:
            assert (stat.S_IMODE(node.st_mode), node.st_gid) == (0o660, sipose_gid), f"{name}:\n{output}"
        else:
            assert node.st_gid != sipose_gid, f"{name}:\n{output}"  # (system rules may still set a mode)
    serial_output = outputs[names.index("pod_serial/ttyACM0")]
    assert "ID_MM_DEVICE_IGNORE=1" in serial_output.splitlines()  # ModemManager leaves the pod alone


# --- the default config ---------------------------------------------------------------------------------


def test_default_config_is_run_config_defaults_plus_the_service_keys() -> None:
    config = json.loads((DEPLOY / "config.json").read_text())
    run_keys = {f.name for f in fields(RunConfig)}
    assert set(config) == run_keys | SERVICE_KEYS
    assert RunConfig(**{k: config[k] for k in run_keys}) == RunConfig()
    assert {k: config[k] for k in SERVICE_KEYS} == {
        "recordings": "/var/lib/sipose/recordings",
        "status_address": "127.0.0.1:8080",
        "reuse_calibration": True,
    }


# --- install.sh (these run in order on the shared install) ----------------------------------------------


@needs_root
def test_install_puts_every_file_in_place(installed) -> None:
    root, _, _ = installed
    uid, gid = _ids(root)
    passwd = next(line for line in _accounts(root)["passwd"].splitlines() if line.startswith("sipose:"))
    assert passwd.split(":")[5:] == ["/var/lib/sipose", "/usr/sbin/nologin"]
    assert uid < 1000 and gid < 1000  # system user and group
    assert (root / "etc/udev/rules.d/99-sipose.rules").read_bytes() == (
        DEPLOY / "99-sipose.rules"
    ).read_bytes()
    assert json.loads((root / "etc/sipose/config.json").read_text()) == json.loads(
        (DEPLOY / "config.json").read_text()
    )
    config = (root / "etc/sipose/config.json").stat()
    assert (stat.S_IMODE(config.st_mode), config.st_uid, config.st_gid) == (0o640, 0, gid)
    assert (root / "etc/default/sipose").read_text().splitlines()[-2:] == [
        "SIPOSE_MODEL_DIR=/opt/sipose/models",
        "SIPOSE_STATE_DIR=/var/lib/sipose",
    ]
    for folder in ("var/lib/sipose", "var/lib/sipose/recordings"):
        st = (root / folder).stat()
        assert (stat.S_IMODE(st.st_mode), st.st_uid, st.st_gid) == (0o750, uid, gid), folder
    models = root / "opt/sipose/models"
    for name in ("sipose_fusion.onnx", "sipose_fusion.int8.onnx", "sipose_fusion.json"):
        assert (models / name).read_bytes() == (REPO / "models/artifacts" / name).read_bytes()
    assert sorted(p.name for p in (models / "blazepose").iterdir()) == [
        "pose_detection.tflite",
        "pose_landmark_full.tflite",
    ]
    link = root / "etc/systemd/system/multi-user.target.wants/sipose.service"
    assert os.readlink(link) == "/etc/systemd/system/sipose.service"  # enabled
    assert "include-system-site-packages = true" in (root / "opt/sipose/venv/pyvenv.cfg").read_text()
    assert not (root / "etc/systemd/system/sipose.service.d").exists()  # default recordings: no drop-in


def _site_packages() -> str:
    import sysconfig

    return sysconfig.get_paths()["purelib"]


@needs_root
def test_installed_sipose_runs(installed) -> None:
    root, _, _ = installed
    venv = root / "opt/sipose/venv/bin"
    # The venv has no dependencies (--no-deps): this venv's are borrowed; `edge` must be the installed copy.
    env = {**os.environ, "PYTHONPATH": _site_packages(), "SIPOSE_MODEL_DIR": str(root / "opt/sipose/models")}
    version = subprocess.run(
        [venv / "sipose", "--version"], capture_output=True, text=True, env=env, cwd=root, timeout=60
    )
    assert version.returncode == 0, version.stderr
    assert version.stdout.strip() == "sipose 0.1.0"
    code = (
        "import edge, edge.paths, edge.perception.fetch_models as f; print(edge.__file__); "
        "print(edge.paths.model_dir()); f.require_models()"
    )
    # cwd: not the checkout, whose edge/ would shadow the installed one for `python -c`.
    where = subprocess.run(
        [venv / "python", "-c", code], capture_output=True, text=True, env=env, cwd=root, timeout=60
    )
    assert where.returncode == 0, where.stderr
    edge_file, model_dir = where.stdout.split()
    assert Path(edge_file).is_relative_to(root / "opt/sipose/venv")
    assert model_dir == str(root / "opt/sipose/models")


@needs_root
def test_install_twice_changes_nothing_and_keeps_the_config(installed) -> None:
    root, _, _ = installed
    config = root / "etc/sipose/config.json"
    edited = config.read_text().replace('"subject": "default"', '"subject": "alice"')
    config.write_text(edited)
    first = _listing(root)
    accounts = _accounts(root)
    out = _install(root, *FAST)
    assert "kept the existing /etc/sipose/config.json" in out
    assert _listing(root) == first
    assert config.read_text() == edited
    assert _accounts(root) == accounts  # the user is not made twice


@needs_root
def test_uninstall_keeps_the_data_and_purge_restores_the_root(installed) -> None:
    root, before, accounts = installed
    live = _live_accounts_digest()
    _install(root, "--uninstall")
    kept = {"etc/sipose/", "etc/sipose/config.json", "var/lib/sipose/", "var/lib/sipose/recordings/"}
    assert set(_listing(root)) == set(before) | kept
    assert "sipose:" in _accounts(root)["passwd"]  # kept: it owns the kept recordings
    _install(root, "--uninstall", "--purge")
    assert _listing(root) == before
    assert _accounts(root) == accounts
    assert _live_accounts_digest() == live


@needs_root
def test_recordings_elsewhere_get_a_drop_in(tmp_path: Path) -> None:
    root = _fresh_root(tmp_path / "root")
    before, accounts = _listing(root), _accounts(root)
    _install(root, *FAST, "--recordings", "/srv/sd/recordings")
    uid, gid = _ids(root)
    st = (root / "srv/sd/recordings").stat()
    assert (stat.S_IMODE(st.st_mode), st.st_uid, st.st_gid) == (0o750, uid, gid)
    assert json.loads((root / "etc/sipose/config.json").read_text())["recordings"] == "/srv/sd/recordings"
    dropin = root / "etc/systemd/system/sipose.service.d/recordings.conf"
    assert "[Service]\nReadWritePaths=-/srv/sd/recordings\n" in dropin.read_text()
    # The unit with its drop-in beside it, as systemd loads them.
    unit_dir = tmp_path / "unit"
    shutil.copytree(root / "etc/systemd/system/sipose.service.d", unit_dir / "sipose.service.d")
    text = (root / "etc/systemd/system/sipose.service").read_text()
    (unit_dir / "sipose.service").write_text(text.replace("=/opt/sipose/venv/", f"={root}/opt/sipose/venv/"))
    result = _verify(unit_dir / "sipose.service")
    assert result.returncode == 0 and result.stdout + result.stderr == "", result.stdout + result.stderr

    _install(root, "--uninstall", "--purge")
    assert _listing(root) == before
    assert _accounts(root) == accounts


def test_install_refuses_bad_options(tmp_path: Path) -> None:
    for args, message in [
        (["--bogus"], "unknown option --bogus"),
        (["--root"], "--root needs a value"),
        (["--purge"], "--purge goes with --uninstall"),
    ]:
        result = subprocess.run(["sh", str(INSTALL), *args], capture_output=True, text=True, timeout=30)
        assert result.returncode != 0 and message in result.stderr, (args, result.stderr)
