"""
Shared command-line plumbing for the bag tools (play, record, replay).

Bad input ends the program with exit status 2 and one line on stderr naming the file and the
problem, never a traceback.
"""

import argparse
import sys
from typing import Callable, List, NoReturn, Optional

from diffdrive_ros.bag.errors import BagError

EXIT_BAD_INPUT = 2


def fail(prog: str, message: str) -> NoReturn:
    """Print ``prog: message`` on stderr and exit with status 2."""
    sys.stderr.write(f'{prog}: error: {message}\n')
    sys.stderr.flush()
    raise SystemExit(EXIT_BAD_INPUT)


def run(prog: str, body: Callable[[Optional[List[str]]], int],
        argv: Optional[List[str]] = None) -> int:
    """
    Run ``body(argv)``, turning bag and file errors into one line and exit status 2.

    :returns: the status ``body`` returns.
    """
    try:
        return body(argv)
    except BagError as err:
        fail(prog, str(err))
    except FileNotFoundError as err:
        fail(prog, f'{err.filename}: no such file or directory')
    except PermissionError as err:
        fail(prog, f'{err.filename}: permission denied')


def parse_remaps(prog: str, items: Optional[List[str]]) -> dict:
    """Parse ``a:=b`` topic remappings into a dict; a malformed one exits with status 2."""
    out = {}
    for item in items or []:
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            fail(prog, f"--remap '{item}': expected FROM:=TO")
        out[src] = dst
    return out


class ArgumentParser(argparse.ArgumentParser):
    """An ``argparse`` parser whose usage errors exit with status 2 in one line."""

    def error(self, message: str) -> NoReturn:
        """Print the error in one line and exit with status 2."""
        fail(self.prog, message)
