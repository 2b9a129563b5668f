"""The README's parameter tables, rendered from the specs (``test/test_readme.py`` checks them)."""

from typing import Sequence

from diffdrive_ros.params.spec import ParamSpec


def markdown_table(specs: Sequence[ParamSpec]) -> str:
    """
    Render specs as the README's parameter table (name, default, range, unit, meaning).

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
