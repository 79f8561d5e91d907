"""No module of the package or its scripts uses another module's private names.

A leading underscore means "this module's own"; a name another module needs is public
API (documented, in ``__all__``, tested). The check reads the source with ``ast``:
imports of a private name from a ``canfield_ros`` module, and attribute access
``<alias>._name`` on a name bound to a ``canfield_ros`` module.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCES = sorted((REPO / 'canfield_ros').rglob('*.py')) + sorted((REPO / 'scripts').glob('*.py'))
#: The package and its layer subpackages (docs/architecture.md): ``from <package> import x``
#: binds a module.
PACKAGES = {'canfield_ros'} | {f'canfield_ros.{p.name}' for p in (REPO / 'canfield_ros').iterdir()
                               if (p / '__init__.py').is_file()}


def _module_of(path: Path) -> tuple[str, str]:
    """(dotted module name, dotted package) of a file inside canfield_ros/, else ('', '')."""
    try:
        relative = path.resolve().relative_to(REPO)
    except ValueError:
        return '', ''
    if not relative.parts or relative.parts[0] != 'canfield_ros':
        return '', ''
    package = '.'.join(relative.parts[:-1])
    return f'{package}.{relative.stem}', package


def _private(name: str) -> bool:
    return name.startswith('_') and not (name.startswith('__') and name.endswith('__'))


def _imported_module(node: ast.ImportFrom, path: Path) -> str:
    """Absolute dotted name of the module ``node`` imports from."""
    if not node.level:
        return node.module or ''
    package = _module_of(path)[1]
    for _ in range(node.level - 1):
        package = package.rpartition('.')[0]
    return '.'.join(part for part in (package, node.module or '') if part)


def seam_violations(source: str, path: Path) -> list[str]:
    """Every use of another canfield_ros module's private name in ``source``."""
    own_module = _module_of(path)[0]
    tree = ast.parse(source, filename=str(path))
    module_aliases: dict[str, str] = {}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = _imported_module(node, path)
            if module in PACKAGES:
                for alias in node.names:
                    if _private(alias.name):
                        found.append(f'{path.name}:{node.lineno}: from {module} import {alias.name}')
                    module_aliases[alias.asname or alias.name] = f'{module}.{alias.name}'
            elif module.startswith('canfield_ros.') and module != own_module:
                found += [f'{path.name}:{node.lineno}: from {module} import {alias.name}'
                          for alias in node.names if _private(alias.name)]
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith('canfield_ros.'):
                    if any(_private(part) for part in alias.name.split('.')):
                        found.append(f'{path.name}:{node.lineno}: import {alias.name}')
                    if alias.asname:
                        module_aliases[alias.asname] = alias.name
                    else:
                        module_aliases['canfield_ros'] = 'canfield_ros'
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and _private(node.attr)):
            continue
        target = node.value
        dotted = []
        while isinstance(target, ast.Attribute):
            dotted.append(target.attr)
            target = target.value
        if isinstance(target, ast.Name) and target.id in module_aliases:
            module = '.'.join([module_aliases[target.id], *reversed(dotted)])
            if module != own_module:
                found.append(f'{path.name}:{node.lineno}: {ast.unparse(node)} '
                             f'(private name of {module})')
    return found


@pytest.mark.parametrize('path', SOURCES, ids=lambda p: f'{p.parent.name}/{p.name}')
def test_no_module_uses_another_modules_private_names(path):
    assert seam_violations(path.read_text(encoding='utf-8'), path) == []


@pytest.mark.parametrize('source, count', [
    ('from canfield_ros.core.kinematics import _circle, Geometry\n', 1),
    ('from canfield_ros import kinematics as kin\nkin._U\nkin.ARM_COUNT\n', 1),
    ('import canfield_ros.core.kinematics as kin\nx = kin._check_arm(1)\n', 1),
    ('import canfield_ros.core.kinematics\ncanfield_ros.kinematics._Z\n', 1),
    ('from .kinematics import _U\n', 1),
    ('from canfield_ros import _private_module\n', 1),
    ('from canfield_ros.core.kinematics import Geometry\nself._x\nobj._y\n', 0),
    ('from canfield_ros import validation\nvalidation.__all__\n', 0),
])
def test_the_check_finds_private_uses(source, count):
    assert len(seam_violations(source, REPO / 'canfield_ros' / 'example.py')) == count


def test_a_module_may_use_its_own_private_names():
    source = 'from canfield_ros.core import workspace as ws\nws._arm_index(1)\n'
    assert seam_violations(source, REPO / 'canfield_ros' / 'core' / 'workspace.py') == []


def test_layer_packages_bind_modules():
    assert seam_violations('from canfield_ros.core import kinematics as kin\nkin._U\n',
                           REPO / 'canfield_ros' / 'apps' / 'example.py') != []
    assert seam_violations('from . import kinematics\nkinematics._U\n',
                           REPO / 'canfield_ros' / 'core' / 'example.py') != []
