"""The docs against the code: the README stays a manual, links resolve, the generated node parameters are current,
the contract's copy matches, and every module or class the architecture page names exists."""
from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hexapod_ros import contract

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
SHARED_CONTRACT = ROOT.parent / "shared" / "CONTRACT.md"


def test_the_readme_is_a_manual_that_fits():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    for heading in ("## The two commands", "## Quick start", "## The node graph", "## Where to read next",
                    "## Troubleshooting"):
        assert heading in text, heading
    assert "bash scripts/run.sh" in text and "bash scripts/test.sh" in text


@pytest.mark.parametrize("page", [ROOT / "README.md", *DOCS], ids=lambda p: p.name)
def test_relative_links_resolve(page):
    broken = [target for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
              if "://" not in target and not (page.parent / target).exists()]
    assert not broken, f"{page.name}: {broken}"


def test_the_node_parameter_tables_are_generated_from_the_code():
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_node_docs.py"), "--check"],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr


def test_the_contract_copy_names_every_topic_of_the_contract_module():
    text = (ROOT / "docs" / "contract.md").read_text()
    added = {contract.SATURATION_TOPIC}      # the project's addition to the contract, named in the copy's note
    missing = [t for t in contract.TOPIC_TYPES if f"`{t}`" not in text and t not in added]
    assert all(f"`{t}`" in text for t in added)
    assert not missing


@pytest.mark.skipif(not SHARED_CONTRACT.exists(), reason="../shared/CONTRACT.md is not beside this clone")
def test_the_contract_copy_matches_the_shared_contract():
    ours = [line for line in (ROOT / "docs" / "contract.md").read_text().splitlines() if not line.startswith("> ")]
    theirs = SHARED_CONTRACT.read_text().splitlines()
    strip = lambda lines: [re.sub(r"(The same text is in `contract/msg/` beside this file\.|In this repository the "
                                  r"message definitions are `msg_defs/msg/`\.)", "", line) for line in lines if line]
    assert strip(ours) == strip(theirs)


def test_every_module_and_class_the_architecture_page_names_exists():
    text = (ROOT / "docs" / "architecture.md").read_text()
    names = set(re.findall(r"`((?:app|core|io|hardware|nodes)\.[\w.]+)`", text))
    assert len(names) > 15
    missing = []
    for dotted in sorted(names):
        parts = ("hexapod_ros." + dotted).split(".")
        for cut in range(len(parts), 1, -1):
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            try:
                for attr in parts[cut:]:
                    obj = getattr(obj, attr)
            except AttributeError:
                missing.append(dotted)
            break
        else:
            missing.append(dotted)
    assert not missing
