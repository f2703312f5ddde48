"""The `btfscan` command line: simulate dense scans, plan and evaluate strategies, render cylinders.

Each verb is a thin shell over the library; errors in the input end the command with a one-line message.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from btfscan.cli import archive, datasets, db, evaluation, reconstruction, remote, rig, server, worker
from btfscan.client import ClientError
from btfscan.dataset import DatasetError
from btfscan.rig.calibrate import CalibrationError
from btfscan.rig.errors import RigError
from btfscan.rig.rectify import CalibrationMismatch, RegistrationFailed
from btfscan.store.db import PlaceholderSecret, SchemaOutdated
from btfscan.store.storage import StorageUnavailable


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="btfscan", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    verbs = [  # in the order `btfscan --help` lists them
        datasets.add_simulate,
        evaluation.add_plan,
        evaluation.add_evaluate,
        evaluation.add_render,
        evaluation.add_cylinder,
        reconstruction.add_commands,
        evaluation.add_benchmark,
        datasets.add_import_ubo,
        datasets.add_export,
        evaluation.add_experiment,
        rig.add_commands,
        db.add_commands,
        archive.add_commands,
        worker.add_commands,
        server.add_commands,
        remote.add_commands,
    ]
    for add in verbs:
        add(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.func(args)
    except (DatasetError, ValueError) as e:
        print(f"btfscan: error: {e}", file=sys.stderr)
        return 2
    except (
        SchemaOutdated,
        PlaceholderSecret,
        ClientError,
        CalibrationError,
        CalibrationMismatch,
        RegistrationFailed,
    ) as e:
        print(f"btfscan: error: {e}", file=sys.stderr)
        return 2
    except RigError as e:
        print(f"btfscan: rig error: {e}", file=sys.stderr)
        return 3
    except StorageUnavailable as e:  # the archive's bucket does not answer
        print(f"btfscan: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
