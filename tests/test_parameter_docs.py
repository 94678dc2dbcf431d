"""docs/parameters.md is what the nodes declare (it is generated from their PARAMS)."""

from pathlib import Path

import pytest

pytestmark = pytest.mark.ros

PAGE = Path(__file__).resolve().parents[1] / 'docs' / 'parameters.md'


def test_the_parameter_page_is_the_nodes_declarations() -> None:
    from delta_bringup import param_docs

    assert PAGE.read_text() == param_docs.render(), (
        'docs/parameters.md differs from the declarations: regenerate it with '
        '`python -m delta_bringup.param_docs > docs/parameters.md`')


def test_every_node_with_a_parameter_list_is_on_the_page() -> None:
    import importlib

    from delta_bringup import param_docs
    from delta_bringup.executables import package_executables

    listed = {(p, e) for p, e, _ in param_docs.NODES}
    for package in ('delta_hw', 'delta_control', 'delta_chess', 'delta_vision',
                    'delta_bringup'):
        for exe in package_executables(package):
            try:
                module = importlib.import_module(f'{package}.{exe}')
            except ImportError:
                continue
            if hasattr(module, 'PARAMS'):
                assert (package, exe) in listed, f'{package}/{exe} is not on the page'
