"""The bag package's names (diffdrive_ros/bag/__init__.py): all there, loaded on first use."""

import subprocess
import sys

import diffdrive_ros.bag as bag
import pytest


def test_every_public_name_loads_from_its_module() -> None:
    """Each name of ``__all__`` is the object its module defines; an unknown one is refused."""
    from diffdrive_ros.bag import errors, reader, writer

    for name in bag.__all__:
        assert getattr(bag, name) is next(getattr(m, name) for m in (errors, reader, writer)
                                          if hasattr(m, name))
    with pytest.raises(AttributeError, match='no attribute'):
        bag.NoSuchThing  # noqa: B018


def test_a_node_needing_only_cdr_does_not_load_the_reader_writer_or_mcap() -> None:
    """base_node imports bag.cdr: the reader, the writer and mcap stay out of its start-up."""
    code = ('import sys\nimport diffdrive_ros.nodes.base_node\n'
            "print(sorted(m for m in ('diffdrive_ros.bag.reader', 'diffdrive_ros.bag.writer', "
            "'mcap') if m in sys.modules))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '[]'
