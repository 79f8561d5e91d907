"""The layers of docs/architecture.md hold in the tree: each module is described there, and
imports go only down the layers (the pure cores import neither ROS nor a layer above)."""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / 'canfield_ros'
DOC = (REPO / 'docs' / 'architecture.md').read_text(encoding='utf-8')
LAYERS = ('core', 'fieldbus', 'ros', 'nodes', 'apps')
#: What each layer may import from the package (docs/architecture.md's picture).
ALLOWED = {
    'core': {'core'},
    'fieldbus': {'core', 'fieldbus'},
    'ros': {'core', 'ros'},
    'nodes': {'core', 'fieldbus', 'ros', 'nodes'},
    'apps': set(LAYERS),
}
#: Third-party roots that mean ROS: the pure layers must not import them.
ROS_ROOTS = ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'lifecycle_msgs', 'std_msgs', 'sensor_msgs',
             'geometry_msgs', 'trajectory_msgs', 'diagnostic_msgs', 'visualization_msgs', 'std_srvs')
MODULES = sorted(p for layer in LAYERS for p in (PACKAGE / layer).glob('*.py') if p.name != '__init__.py')


def test_the_package_is_only_its_layers():
    top = sorted(p.name for p in PACKAGE.iterdir() if p.suffix == '.py' or (p.is_dir() and p.name != '__pycache__'))
    assert top == sorted(['__init__.py', *LAYERS])


@pytest.mark.parametrize('path', MODULES, ids=lambda p: f'{p.parent.name}/{p.name}')
def test_every_module_is_described(path):
    assert path.name in DOC, f'{path.parent.name}/{path.name} is not in docs/architecture.md'


def test_every_module_the_document_names_exists():
    named = {name for folder, name in re.findall(r'`([a-z]+/)?([a-z_]+\.py)`', DOC)
             if folder not in ('test/', 'scripts/')}
    existing = {p.name for p in MODULES}
    assert named - existing == set()


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = '.'.join(('canfield_ros', path.parent.name)) if node.level == 1 else 'canfield_ros'
                module = '.'.join(part for part in (base, node.module or '') if part)
            else:
                module = node.module or ''
            if module in ('canfield_ros', *(f'canfield_ros.{layer}' for layer in LAYERS)):
                found += [(node.lineno, f'{module}.{alias.name}') for alias in node.names]
            else:
                found.append((node.lineno, module))
    return found


@pytest.mark.parametrize('path', MODULES, ids=lambda p: f'{p.parent.name}/{p.name}')
def test_imports_go_down_the_layers(path):
    layer = path.parent.name
    bad = []
    for line, module in _imports(path):
        parts = module.split('.')
        if parts[0] == 'canfield_ros' and len(parts) > 1 and parts[1] not in ALLOWED[layer]:
            bad.append(f'{line}: {module}')
        if layer in ('core', 'fieldbus') and parts[0] in ROS_ROOTS:
            bad.append(f'{line}: {module} (ROS in a pure layer)')
    assert bad == [], f'{layer}/{path.name} imports against the layers: {bad}'
