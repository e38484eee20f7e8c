"""benchmarks/recipes/: the rebuild recipes parse, and one whose inputs are missing stops at once with
a line naming the missing file (exit 2), before any training starts."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

RECIPES = Path(__file__).resolve().parents[1] / "benchmarks" / "recipes"


@pytest.mark.parametrize("name", ["lib.sh", "u4_3500.sh", "ns_1600.sh"])
def test_recipe_parses(name):
    done = subprocess.run(["bash", "-n", str(RECIPES / name)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_nerf_recipe_without_its_parent_names_it_and_exits_2(tmp_path):
    runs = tmp_path / "runs"
    done = subprocess.run(["bash", str(RECIPES / "ns_1600.sh"), str(runs)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    assert f"{runs}/U4_3500/checkpoint.pt is missing" in done.stderr
    assert not runs.exists() or not any(runs.iterdir())
