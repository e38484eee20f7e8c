"""benchmarks/recipes/: the rebuild recipes parse, and one whose inputs are missing stops at once with
a line naming the missing file (exit 2), before any training starts."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

RECIPES = Path(__file__).resolve().parents[1] / "benchmarks" / "recipes"


@pytest.mark.parametrize("name", ["lib.sh", "u4_3500.sh", "ns_1600.sh", "final_96.sh"])
def test_recipe_parses(name):
    done = subprocess.run(["bash", "-n", str(RECIPES / name)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("name,first", [("ns_1600.sh", "U4_3500"), ("final_96.sh", "W05d_s21600")])
def test_recipe_without_its_parent_names_it_and_exits_2(tmp_path, name, first):
    runs = tmp_path / "runs"
    done = subprocess.run(["bash", str(RECIPES / name), str(runs)], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    assert f"{runs}/{first}/checkpoint.pt is missing" in done.stderr
    assert not runs.exists() or not any(runs.iterdir())
