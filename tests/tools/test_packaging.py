"""The package as pip installs it: one version, the licence, where built things go (never into the
installed package), the bundled bench scenarios, and the one-line error of a missing extra."""
from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import pytest

import fmubuild
import orchestrate
from orchestrate import bench, extras
from orchestrate.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_one_version_everywhere(capsys):
    import fmus

    assert orchestrate.__version__ == fmus.__version__ == importlib.metadata.version("sarc-fmi")
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"orchestrate (sarc-fmi) {orchestrate.__version__}"


def test_the_licence_is_the_one_the_metadata_names():
    meta = importlib.metadata.metadata("sarc-fmi")
    assert meta["License-Expression"] == "MIT"
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License") and "Copyright (c) 2026 the SARC-FMI authors" in text


def test_an_installed_package_builds_into_the_user_cache_never_into_itself(monkeypatch, tmp_path):
    monkeypatch.setattr(fmubuild, "CHECKOUT", None)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.delenv(fmubuild.FMU_DIR_VARIABLE, raising=False)
    fmubuild.installed_fmu_dir.cache_clear()
    try:
        folder = fmubuild.default_fmu_dir()
        cache = tmp_path / "cache" / "sarc-fmi"
        assert folder.parent == cache / "fmus"
        assert folder.name.startswith(f"{orchestrate.__version__}-cp{sys.version_info[0]}{sys.version_info[1]}-")
        assert fmubuild.work_dir("runtime") == cache / "runtime"
        monkeypatch.setenv(fmubuild.FMU_DIR_VARIABLE, str(tmp_path / "mine"))
        assert fmubuild.default_fmu_dir() == tmp_path / "mine"
    finally:
        fmubuild.installed_fmu_dir.cache_clear()


def test_a_checkout_builds_into_its_own_folders(monkeypatch):
    monkeypatch.delenv(fmubuild.FMU_DIR_VARIABLE, raising=False)
    assert fmubuild.CHECKOUT == ROOT
    assert fmubuild.default_fmu_dir() == ROOT / "dist" / "fmus"
    assert fmubuild.work_dir("zig-cache") == ROOT / "build" / "zig-cache"


def test_the_first_use_build_is_only_for_the_installed_default_folder(monkeypatch, tmp_path):
    from orchestrate.cosim import files

    # a checkout (make fmus builds there) and a folder the user names are left as they are
    assert files.build_on_first_use(tmp_path) is False
    monkeypatch.setattr(fmubuild, "CHECKOUT", None)
    assert files.build_on_first_use(tmp_path) is False
    assert list(tmp_path.iterdir()) == []


def test_the_bench_scenarios_are_package_data():
    assert bench.DEFAULT_SCENARIO.is_file()
    assert bench.DEFAULT_SCENARIO.parent == orchestrate.scenario.SCENARIO_DIR / "bench"
    assert bench.default_scenario() == str(bench.DEFAULT_SCENARIO)
    # a bench scenario's bare name, as --scenario takes it; the systems it names are the bundled ones
    for path in sorted(bench.BENCH_SCENARIO_DIR.glob("*.toml")):
        assert bench.bench_scenario(path.stem) == str(path)
        assert orchestrate.load(bench.bench_scenario(path.stem)).system_path.is_file()
    assert bench.bench_scenario("ch2-p2p-pid") == "ch2-p2p-pid"


def test_bench_without_its_scenario_is_an_error_not_another_loop(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(bench, "DEFAULT_SCENARIO", tmp_path / "missing.toml")
    assert main(["bench", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "the bench scenario" in err and "missing.toml" in err and "--scenario" in err
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("extra, module, command", [
    ("tune", "optuna", ["tune", "ch2-p2p-sdcarc", "--trials", "2"]),
    ("dask", "distributed", ["sweep", "sdcarc-dist-mass"]),
])
def test_a_missing_extra_is_one_line_naming_the_install(monkeypatch, tmp_path, capsys, extra, module, command):
    monkeypatch.setitem(sys.modules, module, None)  # as if not installed: find_spec gives None
    monkeypatch.chdir(tmp_path)
    assert main(command) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [err.strip()]
    assert f"needs {module}, which is not installed: pip install 'sarc-fmi[{extra}]'" in err
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("extra", sorted(extras.EXTRAS))
def test_require_names_the_extra_of_each_optional_module(monkeypatch, extra):
    module = extras.EXTRAS[extra][0]
    monkeypatch.setitem(sys.modules, module, None)
    with pytest.raises(extras.MissingExtraError) as exc:
        extras.require(extra, "this feature")
    assert isinstance(exc.value, ImportError) and exc.value.extra == extra and exc.value.module == module
    assert str(exc.value) == f"this feature needs {module}, which is not installed: pip install 'sarc-fmi[{extra}]'"
