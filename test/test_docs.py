"""The docs a user pastes from: parameter tables generated from the nodes, every parameter in
config/feedforward.yaml, private remaps quoted, links that resolve."""

import re
from pathlib import Path

import yaml

from lagrange_dynamics.ros.parameter_docs import NODES, refresh

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "doc").glob("*.md"))]


def test_parameter_tables_in_doc_nodes_match_the_nodes_declarations():
    text = (ROOT / "doc" / "nodes.md").read_text()
    for executable in NODES:
        assert f"<!-- parameters: {executable} -->" in text
    assert refresh(text) == text, "run: python -m lagrange_dynamics.ros.parameter_docs --write doc/nodes.md"


def test_feedforward_yaml_names_every_parameter_of_the_node():
    text = (ROOT / "config" / "feedforward.yaml").read_text()
    values = yaml.safe_load(text)["feedforward"]["ros__parameters"]
    table = (ROOT / "doc" / "nodes.md").read_text().split("<!-- parameters: lagrange_feedforward_node -->")[1]
    declared = re.findall(r"^\| `([a-z_]+)` \|", table.split("<!-- end parameters -->")[0], flags=re.M)
    assert len(declared) > 20
    for name in declared:  # set, or shown commented out with an example
        assert name in values or re.search(rf"^\s*# {name}:", text, flags=re.M), name


def test_private_remaps_are_quoted_everywhere():
    unquoted = re.compile(r"-r\s+~/")
    for page in PAGES + [ROOT / "launch" / "feedforward.launch.py"]:
        for number, line in enumerate(page.read_text().splitlines(), 1):
            assert not unquoted.search(line), f"{page.name}:{number}: quote the private remap: {line.strip()}"


def test_relative_links_resolve():
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text()):
            assert (page.parent / target).exists(), f"{page.name}: broken link {target}"
