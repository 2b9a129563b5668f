"""The parameter tables of ``docs/parameters.md``, rendered from the specs (``test_readme.py``)."""

from typing import Sequence

from diffdrive_ros.params.spec import ParamSpec


def markdown_table(specs: Sequence[ParamSpec]) -> str:
    """
    Render specs as a parameter table of the docs (name, default, range, unit, meaning).

    :param specs: the specs, in declaration order.
    :returns: a GitHub-flavoured Markdown table, one row per parameter.
    """
    rows = ['| parameter | default | allowed | unit | meaning |',
            '| --- | --- | --- | --- | --- |']
    for spec in specs:
        meaning = spec.description + (' Read-only at run time.' if spec.read_only else '')
        rows.append(f'| `{spec.name}` | `{spec.default_text()}` | {spec.range_text()} | '
                    f'{spec.unit} | {meaning} |')
    return '\n'.join(rows)
