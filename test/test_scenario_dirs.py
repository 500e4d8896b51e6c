"""Scenario names from any working directory: the package installs its configs as
``share/lyapet_ros/config``, found through the ament index and through the installed
distribution (an editable one names its source tree)."""
import pytest

from lyapet_ros.offline import installed
from lyapet_ros.offline.scenario import find_scenario, scenario_dirs

from conftest import CONFIG


@pytest.mark.slow
def test_a_scenario_name_works_outside_the_repository(tmp_path, lyapet):
    p = lyapet("simulate", "acc_distance", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "scenario acc_distance" in p.stdout and "control events 84" in p.stdout


@pytest.mark.slow
def test_an_unknown_name_outside_the_repository_lists_the_installed_ones(tmp_path, lyapet,
                                                                         one_line_exit_2):
    p = lyapet("simulate", "no_such_scenario", cwd=tmp_path)
    one_line_exit_2(p, "'scenario' = 'no_such_scenario': allowed a params file or one of")
    assert "'acc_distance', 'acc_lead', 'acc_lead_robust', 'acc_speed'" in p.stderr
    assert "'pendulum'" in p.stderr


def test_the_editable_install_is_found_through_its_distribution(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                      # no ./config here
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    dirs = scenario_dirs()
    assert [d.resolve() for d in dirs] == [CONFIG.resolve()]
    assert find_scenario("relay") == CONFIG / "relay.yaml"


def test_an_ament_prefix_that_registers_the_package_is_searched_first(tmp_path,
                                                                      monkeypatch):
    prefix, other = tmp_path / "install", tmp_path / "other"
    share = prefix / "share" / "lyapet_ros" / "config"
    share.mkdir(parents=True)
    (share / "only_here.yaml").write_text((CONFIG / "relay.yaml").read_text())
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages"
    marker.mkdir(parents=True)
    (marker / "lyapet_ros").write_text("")
    (other / "share" / "lyapet_ros" / "config").mkdir(parents=True)   # no marker
    monkeypatch.setenv("AMENT_PREFIX_PATH", f"{other}:{prefix}")
    monkeypatch.chdir(tmp_path)
    dirs = installed.installed_config_dirs()
    assert dirs[0] == share and other / "share" / "lyapet_ros" / "config" not in dirs
    assert find_scenario("only_here") == share / "only_here.yaml"
