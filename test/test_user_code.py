"""A params file with a Python entry is code: loading it stays inside ``--timeout`` and
stops on a signal, a file others could have written is refused, a node that needs no
dynamics never loads them, and a factory or function that exits, raises or gives a rate
that is not positive is one line, never a traceback or a silent exit 0."""
import os
import signal
import subprocess
import time

import pytest

from lyapet_plant_sim.core.params import ParameterError
from lyapet_plant_sim.core.user_system import load_system

from conftest import BIN, CONFIG

#: the registered pendulum, behind a factory of the test's own (``{body}``: what the
#: factory does first; ``{cls}``: the class body changes)
MODULE = '''
import time
from lyapet_ros.examples.pendulum import Pendulum


class Mine(Pendulum):
{cls}


def make(params=None):
{body}
    return Mine()
'''


def module(tmp_path, name, body="    pass", cls="    pass", mode=0o644):
    f = tmp_path / f"{name}.py"
    f.write_text(MODULE.format(body=body, cls=cls))
    f.chmod(mode)
    return f


def config(tmp_path, entry, name="mine"):
    text = (CONFIG / "pendulum.yaml").read_text()
    assert "entry: pendulum " in text
    f = tmp_path / f"{name}.yaml"
    f.write_text(text.replace("entry: pendulum ", f"entry: '{entry}' "))
    return f


def loops_after_marking(tmp_path):
    """A factory that touches ``marker`` and then never returns."""
    marker = tmp_path / "marker"
    f = module(tmp_path, "loops", f"    open({str(marker)!r}, 'w').close()\n"
                                  "    while True:\n        pass")
    return f, marker


def wait_for(pred, timeout, what):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


# -- 5: loading is inside the timeout and stops on a signal ------------------------------
@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize("command", [["run"], ["run", "--processes"],
                                     ["fleet", "--vehicles", "2"]])
def test_a_factory_that_never_returns_ends_the_command_at_its_timeout(tmp_path, domain_id,
                                                                      command, lyapet):
    f, marker = loops_after_marking(tmp_path)
    p = lyapet(command[0], str(config(tmp_path, f"{f}:make")), "--timeout", "3",
               *command[1:], timeout=60)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 1, p.stderr
    assert lines == ["lyapet: error: --timeout 3 s passed while loading the scenario "
                     f"{tmp_path / 'mine.yaml'}"]
    assert marker.exists()                             # it was the factory that looped


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_node_loading_a_factory_that_never_returns_stops_on_a_signal(tmp_path, domain_id,
                                                                       sig):
    f, marker = loops_after_marking(tmp_path)
    node = subprocess.Popen([str(BIN / "trigger_monitor"), "--ros-args", "--params-file",
                             str(config(tmp_path, f"{f}:make"))],
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_for(marker.exists, 60, "the factory to start")
        node.send_signal(sig)
        assert node.wait(timeout=30) == 0
    finally:
        if node.poll() is None:
            node.kill()
        node.communicate()


# -- 7: an entry is code ------------------------------------------------------------------
def test_a_file_entry_others_can_write_is_refused(tmp_path):
    f = module(tmp_path, "writable", mode=0o664)
    with pytest.raises(ParameterError) as e:
        load_system(f"{f}:make")
    assert e.value.name == "entry" and (
        f"{f} is writable by group or others (mode 0664); it runs as your code: chmod "
        f"go-w {f}") in str(e.value)
    f.chmod(0o644)
    assert load_system(f"{f}:make").state_names == ("theta", "omega")


def test_a_file_entry_in_a_directory_others_can_write_is_refused_unless_sticky(tmp_path):
    d = tmp_path / "shared"
    d.mkdir()
    f = module(d, "in_shared")
    d.chmod(0o777)
    with pytest.raises(ParameterError, match=f"its directory {d} is writable by group or "
                                             "others \\(mode 0777\\) and not sticky"):
        load_system(f"{f}:make")
    d.chmod(0o1777)                                    # as /tmp: others cannot replace it
    assert load_system(f"{f}:make").input_names == ("torque",)


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a file to another user needs root")
def test_a_file_entry_owned_by_someone_else_is_refused(tmp_path):
    f = module(tmp_path, "theirs")
    os.chown(f, 12345, 12345)
    with pytest.raises(ParameterError, match=f"{f} is owned by uid 12345, not by you "
                                             f"\\(uid {os.geteuid()}\\) or root"):
        load_system(f"{f}:make")


@pytest.mark.ros
def test_a_node_refuses_a_writable_entry_given_with_p(tmp_path, domain_id, one_line_exit_2):
    f = module(tmp_path, "writable_p", mode=0o666)
    p = subprocess.run([str(BIN / "traffic_meter"), "--ros-args", "--params-file",
                        str(CONFIG / "pendulum.yaml"), "-p", f"model_params.entry:={f}:make"],
                       capture_output=True, text=True, timeout=60)
    one_line_exit_2(p, f"traffic_meter: error: invalid parameter 'model_params.entry' = "
                       f"'{f}:make'")
    assert "is writable by group or others (mode 0666)" in p.stderr


@pytest.mark.ros
def test_the_lossy_relay_never_loads_the_dynamics(tmp_path, domain_id):
    marker = tmp_path / "imported"
    f = module(tmp_path, "marks", f"    open({str(marker)!r}, 'w').close()")
    (tmp_path / "marks.py").write_text(f"open({str(marker)!r}, 'w').close()\n"
                                       + f.read_text())       # at import too
    relay = subprocess.Popen([str(BIN / "lossy_relay"), "--ros-args", "--params-file",
                              str(config(tmp_path, f"{f}:make")), "-p",
                              f"model_params.entry:={f}:make"],
                             stderr=subprocess.PIPE, text=True)
    try:
        line = relay.stderr.readline()              # its first word: it is up
        assert "auth_key_file is not set" in line, line
        relay.send_signal(signal.SIGINT)
        assert relay.wait(timeout=30) == 0
    finally:
        if relay.poll() is None:
            relay.kill()
        relay.communicate()
    assert not marker.exists()
    load_system(f"{f}:make")                        # (the marker works)
    assert marker.exists()


# -- 9: a factory that exits, a rate that is not positive, a function that raises ---------
@pytest.mark.parametrize("body, says", [
    ("    raise SystemExit(0)", "the factory raised SystemExit: 0"),
    ("    import sys\n    sys.exit()", "the factory raised SystemExit"),
])
def test_a_factory_that_exits_is_refused(tmp_path, body, says):
    f = module(tmp_path, f"exits_{len(body)}", body)
    with pytest.raises(ParameterError, match=says):
        load_system(f"{f}:make")


def test_builtins_exit_as_the_factory_is_refused():
    with pytest.raises(ParameterError, match="the factory raised SystemExit"):
        load_system("builtins:exit")


@pytest.mark.parametrize("gamma, says", [("-v", "gamma(0.5) = -0.5"), ("0 * v", "gamma(0.5) = 0"),
                                         ("v - 1", "gamma(0.5) = -0.5"),
                                         ("float('nan')", "gamma(0.5) = nan")])
def test_a_rate_that_is_not_positive_is_refused_at_load(tmp_path, gamma, says):
    cls = ("    Gamma = None\n    Gamma_inv = None\n\n"
           f"    def gamma(self, v):\n        return {gamma}")
    f = module(tmp_path, f"gamma_{abs(hash(gamma))}", cls=cls)
    with pytest.raises(ParameterError) as e:
        load_system(f"{f}:make")
    assert f"{says}: gamma must be positive for v > 0" in str(e.value)


@pytest.mark.slow
def test_a_factory_that_exits_0_makes_lyapet_exit_2_with_one_line(tmp_path, lyapet,
                                                                  one_line_exit_2):
    f = module(tmp_path, "exits", "    raise SystemExit(0)")
    one_line_exit_2(lyapet("simulate", str(config(tmp_path, f"{f}:make"))),
                    "the factory raised SystemExit: 0")
    one_line_exit_2(lyapet("simulate", str(config(tmp_path, "builtins:exit", "b"))),
                    "'model_params.entry' = 'builtins:exit'")


RAISES_LATER = ("    def f(self, t, x, u, params):\n"
                "        if t > 0.4:\n            raise ValueError('boom')\n"
                "        return super().f(t, x, u, params)")
NAN_LATER = ("    def f(self, t, x, u, params):\n        out = super().f(t, x, u, params)\n"
             "        return out * float('nan') if t > 0.4 else out")


@pytest.mark.slow
@pytest.mark.parametrize("command", [["simulate"], ["simulate", "--check-period", "0.01"],
                                     ["run", "--no-auth"]])
def test_a_function_that_raises_mid_run_is_one_line_naming_the_entry(tmp_path, command,
                                                                     lyapet, one_line_exit_2):
    f = module(tmp_path, "raises_later", cls=RAISES_LATER)
    p = lyapet(command[0], str(config(tmp_path, f"{f}:make")), *command[1:])
    one_line_exit_2(p, f"invalid parameter 'model_params.entry' = '{f}:make': allowed a "
                       "system whose functions do not raise (docs/your_system.md): f at t = ")
    assert "raised ValueError: boom" in p.stderr


@pytest.mark.slow
@pytest.mark.parametrize("command", [["simulate"], ["run", "--no-auth"], ["compare"]])
def test_dynamics_that_turn_nan_mid_run_are_one_line(tmp_path, command, lyapet,
                                                      one_line_exit_2):
    f = module(tmp_path, "nan_later", cls=NAN_LATER)
    p = lyapet(command[0], str(config(tmp_path, f"{f}:make")), *command[1:])
    one_line_exit_2(p, "python: solve_ivp failed" if command[0] != "compare"
                    else "lyapet: error: strategy '")
    assert "IntegrationError" in p.stderr if command[0] == "compare" else (
        "lyapet: error: the run cannot go on: python: " in p.stderr)
