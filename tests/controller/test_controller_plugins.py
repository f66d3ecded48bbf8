"""Plug-ins through entry points (issue 26): the out-of-tree package tests/plugin_pkg (a feature
set ``two_corners`` and a control law ``constant_gain`` with its own parameter) is pip-installed
into a temporary folder, never into the venv, and put on the PYTHONPATH of the processes that
should see it. No file of the project names it: the registries find it."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from ibvs_testing import REPO, ibvs_cmd

from schemas import Goal
from services.common.cli_session import cli_node
from services.common.operator import build_goal
from services.common.registry import Registry
from services.controller.featureset import FEATURE_SETS
from services.controller.laws import LAWS
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig

PLUGIN_SRC = REPO / "tests" / "plugin_pkg"


@pytest.fixture(scope="module")
def plugin_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plug-in built and installed (offline, no build isolation) into a temporary target."""
    tmp = tmp_path_factory.mktemp("plugin")
    src = tmp / "src"
    shutil.copytree(PLUGIN_SRC, src)  # the build writes build/ and *.egg-info next to the sources
    target = tmp / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--no-index", "--target", str(target), str(src)], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    return target


def _env(plugin_dir: Path) -> dict[str, str]:
    path = os.pathsep.join(p for p in (str(plugin_dir), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path}


@pytest.fixture
def on_path(plugin_dir: Path) -> Iterator[Path]:
    """The plug-in importable in this process for one test, then gone again."""
    sys.path.insert(0, str(plugin_dir))
    try:
        yield plugin_dir
    finally:
        sys.path.remove(str(plugin_dir))
        for name in [m for m in sys.modules if m.startswith("ibvs_plugin_demo")]:
            del sys.modules[name]


def test_the_registries_do_not_see_the_plugin_unless_installed():
    assert "two_corners" not in FEATURE_SETS.names() and "constant_gain" not in LAWS.names()


def test_entry_points_add_a_feature_set_and_a_law(on_path: Path):
    sets = Registry("feature_sets", {"moments": "services.controller.features:MOMENTS"}, "feature set")
    laws = Registry("laws", {"thesis": "services.controller.law:ControlLaw"}, "control law")
    assert sets.names() == ["moments", "two_corners"] and laws.names() == ["constant_gain", "thesis"]
    fs = sets.get("two_corners")
    assert fs.names == ("x_tl", "y_tl", "x_br", "y_br") and fs.units == ("1",) * 4
    law = laws.get("constant_gain")
    assert set(law.params) == {"constant_gain/k"} and law.feature_sets is None


def test_an_entry_point_adds_a_robot_driver(plugin_dir: Path):
    """`ibvs up --help` (a fresh process, the real registry) lists the plug-in's driver."""
    p = subprocess.run(ibvs_cmd("up", "--help"), capture_output=True, text=True, timeout=60,
                       env={**_env(plugin_dir), "COLUMNS": "400"})
    assert p.returncode == 0, p.stderr
    assert "desk: a plug-in's desk camera" in p.stdout and "sim: the MuJoCo simulator" in p.stdout


def test_a_broken_plugin_is_named_not_fatal(on_path: Path):
    reg = Registry("laws", {"thesis": "services.controller.law:ControlLaw", "gone": "no_such_module:X"},
                   "control law")
    with pytest.raises(KeyError, match=r"control law 'gone' failed to load: ModuleNotFoundError"):
        reg.get("gone")
    assert set(reg.load_all()) == {"thesis", "constant_gain"}


def test_the_cli_lists_plugins(plugin_dir: Path):
    p = subprocess.run(ibvs_cmd("up", "--help"), capture_output=True, text=True, cwd=REPO,
                       env=_env(plugin_dir), timeout=60)
    assert p.returncode == 0, p.stderr
    lines = {ln.split()[0] + " " + ln.split()[1]: ln for ln in p.stdout.splitlines() if ln.count(" ") > 2
             and ln.split()[0] in ("feature", "control")}
    assert "two_corners" in lines["feature sets"] and "points" in lines["feature sets"]
    assert "constant_gain" in lines["control laws"] and "visp" in lines["control laws"]


def test_a_plugin_law_flies_a_plugin_feature_set_to_success(plugin_dir: Path, tmp_path: Path):
    """Lockstep: the controller (with the plug-in on its path) takes the law's own parameter from
    a parameter file and the goal's feature set by name, and the flight succeeds; ``ibvs params``
    lists the plug-in's parameter with its description."""
    params = tmp_path / "plugin.yaml"
    params.write_text("law: constant_gain\nconstant_gain/k: 1.0\n")
    env = {"PYTHONPATH": _env(plugin_dir)["PYTHONPATH"]}
    with Stack(StackConfig(mode="lockstep", params=params, env=env, log_level="WARNING")) as stack:
        bus = {"IBVS_ENDPOINT": stack.settings.endpoint, "IBVS_ROBOT": stack.settings.robot}
        p = subprocess.run(ibvs_cmd("params", "get", "law", "constant_gain/k"), capture_output=True,
                           text=True, cwd=REPO, timeout=60, env={**os.environ, **bus})
        assert p.returncode == 0, p.stdout + p.stderr
        assert "constant_gain " in p.stdout and "plug-in law constant_gain: gain k" in p.stdout, p.stdout
        goal: Goal = build_goal(0, depth=1.0, features="two_corners", timeout_s=60.0)
        with cli_node(stack.settings, "t-plugin") as node:
            rep = fly(node, THESIS_SCENARIOS["small"], goal=goal)
    assert rep.status == "SUCCEEDED", rep
    assert rep.final_position_error_mm is not None and rep.final_position_error_mm < 20.0, rep


def test_a_law_that_redeclares_a_core_parameter_cannot_change_it():
    from services.controller.laws import register_law
    from services.controller.params import Params, Spec, specs

    class Greedy:
        name = "greedy_test"
        feature_sets = None
        params = {"v_max": Spec("float", 99.0, "a plug-in's mistake", 0.0, 1000.0),
                  "greedy/k": Spec("float", 1.0, "its own", 0.0, 10.0)}

    register_law(Greedy)
    try:
        p = Params()
        assert p["v_max"] == 0.2 and specs()["v_max"].hi == 10.0 and p["greedy/k"] == 1.0
    finally:
        LAWS.unregister("greedy_test")
    assert "greedy/k" not in specs()
