"""`sipose train`: train the fusion network (models/train.py) on a built data set.

    sipose train [--data DIR] [--out DIR] [--max-minutes M] [--use-shape 0|1] [--resume] ...

The arguments go to `python -m models.train` unchanged (one option per field of models.train.TrainConfig;
`sipose train --help` lists them). torch is imported only when the command runs, so the rest of the CLI
starts fast; without the `train` extra (pip install 'sipose[train]') it fails with one line.
"""

from __future__ import annotations

import argparse

from edge.cli import EXIT_FAILED, EXIT_OK, CliError


def register(groups: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = groups.add_parser(
        "train", help="train the fusion network on a built data set", add_help=False, prefix_chars="\0"
    )
    p.add_argument("train_args", nargs=argparse.REMAINDER, help="options of python -m models.train")
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    try:
        import torch  # noqa: F401

        from models import train
    except ImportError as exc:
        raise CliError(f"training needs the `train` extra (pip install 'sipose[train]'): {exc}") from None
    return EXIT_OK if train.main(list(args.train_args)) == 0 else EXIT_FAILED
