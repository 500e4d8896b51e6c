"""The lean wire set-up (issue 20): its levers parsed and refused by name, the nodes it
builds (no parameter services, no event records, a best-effort state reader), the Fast
DDS profile it writes, and a lean run over DDS that equals the offline reference with the
meter's event books rebuilt from the controls."""
from xml.etree import ElementTree

import numpy as np
import pytest

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.run_config import RunConfig
from lyapet_plant_sim.core.wire_mode import LEVERS, levers
from lyapet_plant_sim.node.node_options import node_options, wire_given
from lyapet_plant_sim.node.plant_sim import PlantSim
from lyapet_ros.core.monitor_loop import MonitorLoop, Stale
from lyapet_ros.meter.summary import REBUILT_EVENTS
from lyapet_ros.net.profile import CONTROL_GROUP, FASTDDS_PROFILE, fastdds_profile, lean_env
from lyapet_ros.nodes.trigger_monitor import TriggerMonitor
from lyapet_ros.offline.scenario import load_scenario
from lyapet_ros.report.text import compare_with_reference
from lyapet_ros.tools.runner import RunOptions, run_dds

from conftest import ROOT

NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"


# -- the set-ups ---------------------------------------------------------------------------
def test_standard_lean_and_single_levers():
    assert levers("standard") == frozenset()
    assert levers("lean") == frozenset(LEVERS) and len(LEVERS) == 6
    assert levers("no_events+state_best_effort") == {"no_events", "state_best_effort"}
    assert RunConfig(wire="lean").wire == "lean"


@pytest.mark.parametrize("bad", ["", "thin", "lean+no_events", "no_events+", "Lean"])
def test_an_unknown_set_up_is_refused_by_name(bad):
    with pytest.raises(ParameterError, match=r"'wire' = .*allowed 'standard', 'lean', or "
                                             r"levers joined by '\+' from: state_best_effort"):
        RunConfig(wire=bad)


def test_a_lean_node_is_built_without_services_rosout_or_type_description():
    opts = node_options("lean")
    assert opts["start_parameter_services"] is False and opts["enable_rosout"] is False
    (p,) = opts["parameter_overrides"]
    assert (p.name, p.value) == ("start_type_description_service", False)
    assert node_options("standard") == {} == node_options("no_events+link_timing")


def test_the_set_up_is_read_from_the_arguments_as_rcl_will(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    wire: lean\n"
                 "plant_sim:\n  ros__parameters:\n    wire: no_events\n")
    argv = ["x", "--ros-args", "--params-file", str(f)]
    assert wire_given(argv, "trigger_monitor") == "lean"
    assert wire_given(argv, "plant_sim") == "no_events"             # its own section wins
    assert wire_given([*argv, "-p", "wire:=standard"], "trigger_monitor") == "standard"
    assert wire_given([*argv, "-p", "plant_sim:wire:=lean"], "plant_sim") == "lean"
    assert wire_given([*argv, "-r", "__node:=plant_sim"], "trigger_monitor") == "no_events"
    assert wire_given(["x", "--ros-args", "-p", "wire:=thin"], "plant_sim") == "standard"
    assert wire_given(["x"], "plant_sim") == "standard"


# -- the Fast DDS profile ------------------------------------------------------------------
def test_the_standard_profile_is_unchanged_and_lean_adds_its_levers():
    assert fastdds_profile(20.0, "standard") == FASTDDS_PROFILE
    lean = ElementTree.fromstring(fastdds_profile(20.0, "lean", ("/control", "/car2/control")))
    hb = lean.find(f".//{NS}data_writer/{NS}times/{NS}heartbeatPeriod")
    assert (hb.find(f"{NS}sec").text, hb.find(f"{NS}nanosec").text) == ("1", "0")
    disc = lean.find(f".//{NS}participant//{NS}discovery_config")
    assert disc.find(f"{NS}leaseDuration/{NS}sec").text == "60"
    assert disc.find(f"{NS}leaseAnnouncement/{NS}sec").text == "20"
    groups = {r.get("profile_name"): r.find(f".//{NS}multicastLocatorList//{NS}udpv4")
              for r in lean.iter(f"{NS}data_reader")}
    assert set(groups) == {"lyapet_reader", "/control", "/car2/control", "ros_discovery_info"}
    assert groups["lyapet_reader"] is None
    for name in ("/control", "/car2/control", "ros_discovery_info"):
        assert (groups[name].find(f"{NS}address").text, int(groups[name].find(
            f"{NS}port").text)) == CONTROL_GROUP
    assert CONTROL_GROUP[1] < 7400                   # below every Fast DDS port
    only = ElementTree.fromstring(fastdds_profile(20.0, "one_copy_control"))
    assert only.find(f".//{NS}discovery_config") is None
    assert lean_env("lean", "10.213.0.1") == {"ROS_DISCOVERY_SERVER": "10.213.0.1:11811"}
    assert lean_env("no_events", "10.213.0.1") == {}


# -- missed samples (a best-effort stream) -------------------------------------------------
def test_the_monitor_counts_the_samples_it_never_took():
    s = load_scenario("acc_distance")
    m = MonitorLoop(s.design, s.monitor, s.strategy(), sample_period=0.01)
    for k in (0, 1, 2, 5, 6, 10, 11, 12, 13):      # 3, 4 lost; 7, 8, 9 lost
        m.take(round(k * 1e7), s.x0)
    c = m.counters()
    assert (c["missed_samples"], c["longest_gap_samples"], c["samples"]) == (5, 3, 9)
    # the last sample again is a repeat (a resend: no incident), an earlier one is not
    with pytest.raises(Stale) as again:
        m.admit(round(13 * 1e7), s.x0)
    with pytest.raises(Stale) as earlier:
        m.admit(round(12 * 1e7), s.x0)
    assert again.value.repeat and not earlier.value.repeat


# -- over DDS -------------------------------------------------------------------------------
@pytest.mark.ros
def test_lean_nodes_have_no_parameter_services_and_standard_ones_do(ros):
    r = ros()
    lean = r.add(TriggerMonitor(context=r.ctx, **node_options("lean")))
    standard = r.add(PlantSim(context=r.ctx))
    assert [s.srv_name for s in lean.services] == []
    names = {s.srv_name.rsplit("/", 1)[1] for s in standard.services}
    assert {"get_parameters", "set_parameters", "list_parameters",
            "describe_parameters"} <= names
    assert lean.get_parameter("start_type_description_service").value is False


@pytest.mark.ros
def test_a_lean_lockstep_run_equals_the_offline_reference_with_events_rebuilt(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0, wire="lean")
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    ref = scen.reference()
    assert rep.status == "complete" and compare_with_reference(rep, ref)["identical"]
    np.testing.assert_allclose(rep.p, ref.p, rtol=0, atol=1e-12)
    d = rep.dds
    assert d.wire_setup == "lean" and d.rebuilt["events"] == REBUILT_EVENTS
    assert d.rebuilt["monitor_published"] == (f"from the monitor's stats ({ref.n_events}), "
                                              f"not from the controls received "
                                              f"({ref.n_events})")
    assert d.messages.events == d.messages.control == ref.n_events == d.monitor_published
    assert d.tally_complete and d.event_records[0]["rebuilt"] == "from /control"
    mon = d.nodes["trigger_monitor"]
    assert mon.published == ref.n_events and mon.missed_samples == 0


@pytest.mark.ros
def test_a_standard_run_books_the_monitors_event_records(domain_id):
    scen = load_scenario("acc_distance").with_overrides(t_end=20.0)
    rep = run_dds(scen, RunOptions(domain_id=domain_id, timeout=300))
    assert rep.dds.wire_setup == "standard" and rep.dds.rebuilt == {}
    assert "rebuilt" not in rep.dds.event_records[0] and "V" in rep.dds.event_records[0]


def test_the_shipped_lean_profile_is_the_beds():
    assert (ROOT / "config" / "fastdds_lean.xml").read_text() == fastdds_profile(20.0, "lean")


@pytest.mark.slow
@pytest.mark.parametrize("cmd", ["run", "net", "fleet"])
def test_an_unknown_wire_on_the_command_line_is_one_line(cmd, lyapet, one_line_exit_2):
    one_line_exit_2(lyapet(cmd, "acc_distance", "--wire", "thin"),
                    "invalid parameter 'wire' = 'thin': allowed 'standard', 'lean', or levers")
