"""The numbers the README states about configuration are the ones in config/.

Every row of the README's parameter tables whose default is a plain value is compared
with what the node gets from its parameter files, and so are the figures the README's
prose gives for heartbeats and the SYNC period. A default changed in config/ without the
README (or the other way round) fails here.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import yaml

from canfield_ros.ros.config import default_config_dir, load_parameters

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / 'README.md').read_text(encoding='utf-8')
CONFIG = default_config_dir()

# Each node's parameter files, in the order ROS applies them (later files win).
NODE_FILES = {
    'controller': ('geometry.yaml', 'controller.yaml'),
    'can_bridge': ('geometry.yaml', 'drives.yaml', 'can_bus.yaml', 'can_bridge.yaml'),
    'fault_monitor': ('geometry.yaml', 'fault_monitor.yaml'),
    'drive_sim': ('geometry.yaml', 'drives.yaml', 'can_bus.yaml', 'drive_sim.yaml'),
}


def node_parameters(node: str) -> dict:
    values: dict = {}
    for name in NODE_FILES[node]:
        values.update(load_parameters(CONFIG / name, f'/canfield/{node}'))
    return values


def table_rows(node: str) -> list[tuple[str, str]]:
    """(parameter, default cell) of the README's table for ``node``."""
    start = README.index(f'**{node}** (`config/')
    end = README.index('\n\n**', start + 1) if '\n\n**' in README[start + 1:] else len(README)
    block = README[start:end]
    table = block[block.index('\n|'):]
    rows = []
    header = None
    for line in table.splitlines():
        if not line.startswith('|'):
            if header is not None:
                break
            continue
        cells = [c.strip() for c in line.strip('|').split('|')]
        if header is None:
            header = cells
            continue
        if set(cells[0]) <= {'-', ' '}:
            continue
        rows.append((cells[0], cells[header.index('default')]))
    return rows


def parse_default(cell: str):
    """A README default cell as a Python value, or None if it is not a plain value."""
    cell = cell.strip().strip('`')
    if cell in ('', '–', 'as can_bridge', 'as the controller'):
        return None
    repeat = re.fullmatch(r'\[(.+)\]×(\d+)', cell)
    if repeat:
        item = parse_default(repeat.group(1))
        return None if item is None else [item] * int(repeat.group(2))
    text = cell.replace('NaN', '.nan')
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return None
    def number(v):
        return int(v, 16) if isinstance(v, str) and re.fullmatch(r'0x[0-9A-Fa-f]+', v) else v
    if isinstance(value, list):
        return [number(v) for v in value]
    return number(value)


def same(a, b) -> bool:
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) \
            and not isinstance(a, bool) and not isinstance(b, bool):
        return (math.isnan(a) and math.isnan(b)) or math.isclose(a, b, rel_tol=1e-12)
    if isinstance(a, str) and isinstance(b, int) and re.fullmatch(r'0x[0-9A-Fa-f]+', a):
        return int(a, 16) == b    # a string of config/ (an object) the README cell spells
    return a == b


@pytest.mark.parametrize('node', sorted(NODE_FILES))
def test_parameter_table_defaults_equal_the_config_files(node):
    values = node_parameters(node)
    checked = []
    for names, cell in table_rows(node):
        names = [n.strip().strip('`') for n in names.split(',')]
        expected = parse_default(cell)
        if expected is None or len(names) != 1 or not names[0] or names[0].startswith('.'):
            continue
        name = names[0]
        assert name in values, f'README lists {node} parameter {name}, not in config/'
        assert same(values[name], expected), (
            f'README says {node} {name} = {cell}, config/ says {values[name]!r}')
        checked.append(name)
    assert len(checked) >= 10, f'only {checked} checked for {node}: is the table parsed?'


def test_figures_in_the_prose_equal_the_config_files():
    drives = node_parameters('can_bridge')
    claims = [
        (r'every `sync_period` \((\d+) ms\)', drives['sync_period'] * 1000),
        (r'\*\*heartbeat\*\* 0x700\+id\s+every (\d+) ms \(0x1017\)', drives['heartbeat_period_ms']),
        (r'consume \(0x1016, (\d+) ms\)', drives['master_heartbeat_timeout_ms']),
        (r'from\s+`master_heartbeat_timeout_ms` \((\d+) ms', drives['master_heartbeat_timeout_ms']),
        (r'\(every\s+`master_heartbeat_period_ms`,\s+(\d+) ms\)', drives['master_heartbeat_period_ms']),
    ]
    for pattern, value in claims:
        found = re.findall(pattern, README)
        assert found, f'README no longer says {pattern!r}: update this test with it'
        for text in found:
            assert float(text) == pytest.approx(value), (pattern, text, value)


def test_readme_links_only_files_inside_the_repository():
    for target in re.findall(r'\]\(([^)#]+)(?:#[^)]*)?\)', README):
        if re.match(r'[a-z]+://', target):
            continue
        path = (ROOT / target).resolve()
        assert ROOT in path.parents or path == ROOT, f'README links outside the repo: {target}'
        assert path.exists(), f'README links a missing file: {target}'
    assert '../shared' not in README
