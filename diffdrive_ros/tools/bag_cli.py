"""
Shared command-line plumbing for the bag tools (play, record, replay).

Bad input ends the program with exit status 2 and one line on stderr naming the file and the
problem, never a traceback.
"""

import argparse
from contextlib import contextmanager
import sys
from typing import Any, Callable, Iterator, List, NoReturn, Optional
import warnings

from diffdrive_ros.bag.errors import BagError
from diffdrive_ros.bag.reader import BagWarning

EXIT_BAD_INPUT = 2


def fail(prog: str, message: str) -> NoReturn:
    """Print ``prog: message`` on stderr (one line) and exit with status 2."""
    message = ' '.join(str(message).split())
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


@contextmanager
def bag_warnings(prog: str) -> Iterator[None]:
    """
    Print the bag layer's warnings raised in the body as ``prog: warning: text``, one line each.

    (Python's own display of a warning takes two lines and names the source line.) Each text
    is printed once, when the body ends normally: a body that fails prints its one error line
    only. Other warnings pass through.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always', BagWarning)
        yield
    seen = set()
    for w in caught:
        if not issubclass(w.category, BagWarning):
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
        elif str(w.message) not in seen:
            seen.add(str(w.message))
            sys.stderr.write(f'{prog}: warning: {w.message}\n')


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


@contextmanager
def ros_node(prog: str, name: str) -> Iterator[Any]:
    """
    Run the body with rclpy initialised and a node ``name``, in the Jazzy ``main()`` shape.

    Ctrl-C (``KeyboardInterrupt``) and an external shutdown (SIGTERM) end the body quietly,
    including the ``RCLError`` rclpy raises when the signal lands while the executor builds a
    wait set; the node is destroyed and rclpy shut down in every case, so a tool exits 0 with
    no traceback.

    :param prog: the program name, passed to ``rclpy.init``.
    :param name: the node name.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=[prog])
    node = None
    try:
        node = rclpy.create_node(name)
        yield node
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # A signal can shut rclpy down while the executor builds its next wait set; rclpy then
        # raises RCLError ("the given context is not valid") instead of
        # ExternalShutdownException (seen once in the demo's record under load). The same
        # ending; any other error, with rclpy still up, is raised.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
