"""The ``gaac`` command's entry point: it imports the CLI (torch, gymnasium: seconds) inside
the guard, so that Ctrl-C at any moment ends with one line and exit code 130, no traceback."""

import sys


def main() -> int:
    try:
        from gaac.cli import main as cli

        return cli()
    except KeyboardInterrupt:
        try:
            sys.stderr.write("error: interrupted\n")
        except BaseException:  # noqa: BLE001, S110 - nothing left to report to
            pass
        return 130
