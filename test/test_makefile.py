"""
The Makefile's demo targets write under ``out/`` only; ``make docs-pictures`` refreshes docs/.

A newcomer who runs ``make demo-world`` in a fresh clone must not find a tracked file changed
afterwards. The recipes are read with ``make -n`` (print, do not run), with the venv and the
tf2_msgs build taken as done (``-o``), so nothing is built or run.
"""

import os
from pathlib import Path
import re
import shutil
import subprocess

import pytest

REPO = Path(__file__).resolve().parents[1]
DEMOS = ('demo', 'demo-fleet', 'demo-world', 'calibration-demo', 'rviz-view', 'demo-learn')
#: The pictures in docs/ that no demo draws: the Foxglove view's (tools/view_picture.py needs
#: node and chromium) and the dynamic model's step, recorded by hand (docs/equations.md).
NOT_FROM_A_DEMO = {'view.png', 'dynamic_step.png'}

pytestmark = pytest.mark.skipif(shutil.which('make') is None, reason='needs make')


def _recipe(target: str) -> str:
    """Return what ``make -n TARGET`` would run, the stamps taken as up to date."""
    venv = REPO / '.venv'
    env = {k: v for k, v in os.environ.items() if not k.startswith('MAKE')}
    result = subprocess.run(
        ['make', '-n', '-o', '.venv/.installed', '-o', str(venv / 'tf2_msgs' / '.built'),
         target], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return result.stdout


@pytest.mark.parametrize('target', DEMOS)
def test_a_demo_target_writes_nothing_in_docs(target: str) -> None:
    """No demo recipe names docs/: its outputs stay under out/."""
    recipe = _recipe(target)
    assert 'out/' in recipe, recipe
    assert 'docs/' not in recipe, f'make {target} writes into docs/:\n{recipe}'


def test_docs_pictures_refreshes_every_picture_a_demo_draws() -> None:
    """``make docs-pictures`` runs the demos and copies each picture from out/ over docs/."""
    recipe = _recipe('docs-pictures')
    for target in DEMOS:
        assert _recipe(target).strip() in recipe, f'docs-pictures does not run make {target}'
    pairs = re.findall(r'(out/[\w/.-]+\.png):docs/([\w.-]+\.png)', recipe)
    assert pairs, recipe
    copied = {name for _, name in pairs}
    tracked = {p.name for p in (REPO / 'docs').glob('*.png')}
    assert copied == tracked - NOT_FROM_A_DEMO


def test_the_rviz_view_usage_is_what_make_rviz_view_runs() -> None:
    """tools/rviz_view.py's docstring says ``make rviz-view`` runs its two steps: the same."""
    recipe = _recipe('rviz-view')
    doc = (REPO / 'tools' / 'rviz_view.py').read_text().split('"""')[1]
    steps = [line.strip()[len('python '):] for line in doc.splitlines()
             if line.strip().startswith('python tools/rviz_view.py')]
    assert len(steps) == 2, doc
    for step in steps:
        assert step in recipe, f'{step!r} is not what make rviz-view runs:\n{recipe}'
