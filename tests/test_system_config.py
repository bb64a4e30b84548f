"""System building and TOML loading: every bad input is refused with a message that names it."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from kneecosim.cosim.master import Execution
from kneecosim.cosim.python_component import FunctionComponent, PythonComponent
from kneecosim.cosim.system import Connection, System, SystemConfigError, register_source, source_kinds


class Gain(PythonComponent):
    """y = k·u, with k a parameter (default 2)."""

    inputs = ("u",)
    outputs = ("y",)
    parameters = ("k",)

    def setup(self, start_time, parameters):
        super().setup(start_time, parameters)
        self.k = self.parameter_values.get("k", 2.0)

    def step(self, t, h):
        self.y[0] = self.k * self.u[0]


def const(name: str, value: float = 1.0) -> FunctionComponent:
    return FunctionComponent(name, lambda t, h, u: [value], inputs=(), outputs=("y",))


def small_system() -> System:
    s = System(base_step=0.001)
    s.add(const("src"))
    s.add(Gain("g"), parameters={"k": 3.0})
    return s


# -- connections ------------------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["src.y -> g.u", " src.y->g.u ", ("src.y", "g.u")])
def test_connection_forms_parse_to_the_same_thing(spec):
    assert Connection.parse(spec) == Connection("src", "y", "g", "u")
    assert str(Connection.parse(spec)) == "src.y -> g.u"


@pytest.mark.parametrize("spec", ["src.y g.u", "src.y -> g", "src -> g.u", "a.b.c -> g.u", ("src.y",), 42])
def test_malformed_connection_is_refused(spec):
    with pytest.raises(SystemConfigError, match="form"):
        Connection.parse(spec)


def test_connection_to_missing_output_names_it_and_lists_the_outputs():
    s = small_system()
    with pytest.raises(SystemConfigError) as e:
        s.connect("src.nope -> g.u")
    assert "'nope'" in str(e.value) and "['y']" in str(e.value) and "output" in str(e.value)


def test_connection_to_missing_input_names_it_and_lists_the_inputs():
    s = small_system()
    with pytest.raises(SystemConfigError) as e:
        s.connect("src.y -> g.knee_angle")
    assert "'knee_angle'" in str(e.value) and "['u']" in str(e.value) and "input" in str(e.value)


def test_connection_to_missing_component_lists_the_components():
    s = small_system()
    with pytest.raises(SystemConfigError) as e:
        s.connect("walker.knee_r -> g.u")
    assert "'walker'" in str(e.value) and "['src', 'g']" in str(e.value)


def test_input_driven_twice_by_connections_is_refused():
    s = small_system()
    s.add(const("src2"))
    s.connect("src.y -> g.u")
    with pytest.raises(SystemConfigError, match=r"'g\.u' is driven twice.*src\.y -> g\.u.*src2\.y -> g\.u"):
        s.connect("src2.y -> g.u")


def test_input_driven_by_connection_and_constant_is_refused():
    s = small_system()
    s.set_input("g.u", 5.0)
    with pytest.raises(SystemConfigError, match=r"'g\.u' is driven twice.*constant 5\.0"):
        s.connect("src.y -> g.u")


# -- components -------------------------------------------------------------------------------------


@pytest.mark.parametrize("step", [0.0015, 0.0005, 0.0, -0.001])
def test_step_not_integer_multiple_of_base_step_names_component_step_and_base(step):
    s = System(base_step=0.001)
    with pytest.raises(SystemConfigError) as e:
        s.add(Gain("ctrl"), step=step)
    msg = str(e.value)
    assert "'ctrl'" in msg and repr(step) in msg and "0.001" in msg


def test_step_multiple_is_exact_for_decimal_steps():
    s = System(base_step=0.001)
    s.add(Gain("ctrl"), step=0.01)
    s.add(Gain("fast"), step=0.001)
    assert [m.multiple for m in s.members] == [10, 1]


def test_unknown_parameter_lists_the_declared_ones():
    s = System(base_step=0.001)
    with pytest.raises(SystemConfigError, match=r"no parameter \['K'\].*\['k'\]"):
        s.add(Gain("g"), parameters={"K": 1.0})


def test_non_numeric_parameter_and_bad_base_step_are_refused():
    with pytest.raises(SystemConfigError, match="'k' = 'big' is not a number"):
        System(0.001).add(Gain("g"), parameters={"k": "big"})
    with pytest.raises(SystemConfigError, match="base_step"):
        System(0.0)


def test_duplicate_component_name_is_refused():
    s = small_system()
    with pytest.raises(SystemConfigError, match="'g' is already"):
        s.add(Gain("g"))


def test_not_a_component_is_refused():
    with pytest.raises(SystemConfigError, match="not a Component"):
        System(0.001).add(object())  # type: ignore[arg-type]


def test_per_trial_parameter_override_reaches_the_component_and_unknown_is_refused():
    s = small_system()
    s.set_input("g.u", 1.5)
    ex = Execution(s, parameters={"g.k": 4.0})
    ex.initialize()
    ex.step()
    assert ex.value("g.y") == 6.0
    with pytest.raises(SystemConfigError, match=r"no parameter 'kk'.*\['k'\]"):
        Execution(s, parameters={"g.kk": 1.0})
    with pytest.raises(SystemConfigError, match="no component 'h'"):
        Execution(s, parameters={"h.k": 1.0})


# -- TOML -------------------------------------------------------------------------------------------

FACTORY_MODULE = """
from kneecosim.cosim.python_component import PythonComponent

class Ramp(PythonComponent):
    outputs = ("y",)
    parameters = ("slope",)
    def step(self, t, h):
        self.y[0] = self.parameter_values.get("slope", 1.0) * (t + h)

class Gain(PythonComponent):
    inputs = ("u",)
    outputs = ("y",)
    def __init__(self, name, k=1.0):
        super().__init__(name)
        self.k = k
    def step(self, t, h):
        self.y[0] = self.k * self.u[0]

def not_a_component(name):
    return 42
"""


@pytest.fixture
def toml_dir(tmp_path, monkeypatch) -> Path:
    (tmp_path / "kc_test_factories.py").write_text(FACTORY_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def write(dir_: Path, text: str) -> Path:
    p = dir_ / "system.toml"
    p.write_text(textwrap.dedent(text))
    return p


GOOD = """
base_step = 0.001
[components.ramp]
python = "kc_test_factories:Ramp"
step = 0.01
parameters = { slope = 2.0 }
[components.gain]
python = "kc_test_factories:Gain"
options = { k = 3.0 }
[[connections]]
from = "ramp.y"
to = "gain.u"
"""


def test_toml_system_loads_and_runs(toml_dir):
    s = System.from_toml(write(toml_dir, GOOD))
    assert [m.name for m in s.members] == ["ramp", "gain"]
    assert [m.multiple for m in s.members] == [10, 1]
    ex = Execution(s)
    ex.initialize()
    ex.run_until(0.025)
    # ramp last stepped at t = 0.02 (h = 0.01): y = 2·0.03; gain multiplies by 3 every 1 ms
    assert ex.value("ramp.y") == pytest.approx(2.0 * 0.03, abs=1e-15)
    assert ex.value("gain.y") == pytest.approx(3.0 * 2.0 * 0.03, abs=1e-15)


def test_toml_connections_as_strings(toml_dir):
    text = GOOD[: GOOD.index("[[connections]]")] + 'connections = ["ramp.y -> gain.u"]\n'
    text = text.replace('connections = ["ramp.y -> gain.u"]\n', "")
    text = 'connections = ["ramp.y -> gain.u"]\n' + text
    s = System.from_toml(write(toml_dir, text))
    assert s.connections == (Connection("ramp", "y", "gain", "u"),)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda t: "seed = 3\n" + t, r"top level: unknown key 'seed'; allowed keys are \['base_step'"),
        (lambda t: t.replace("step = 0.01\n", "step = 0.01\nrate = 100\n"),
         r"\[components\.ramp\]: unknown key 'rate'; allowed keys are \['step', 'parameters'"),
        (lambda t: t.replace('from = "ramp.y"', 'from = "ramp.y"\nvia = "x"'),
         r"connections\[0\]: unknown key 'via'; allowed keys are \['from', 'to'\]"),
        (lambda t: t.replace("step = 0.01", "step = 0.0125"),
         r"'ramp': step 0\.0125 s is not a positive integer multiple of the base step 0\.001 s"),
        (lambda t: t.replace('to = "gain.u"', 'to = "gain.v"'), r"'gain' has no input 'v'; its inputs are \['u'\]"),
        (lambda t: t.replace("slope = 2.0", "slop = 2.0"), r"no parameter \['slop'\]; its parameters are \['slope'\]"),
        (lambda t: t.replace("base_step = 0.001\n", ""), "base_step is missing"),
        (lambda t: t.replace('python = "kc_test_factories:Ramp"', 'python = "kc_test_factories.Ramp"'),
         "'module:factory'"),
        (lambda t: t.replace("kc_test_factories:Ramp", "kc_no_such_module:Ramp"), "cannot import module"),
        (lambda t: t.replace("kc_test_factories:Ramp", "kc_test_factories:Rampe"), "has no attribute 'Rampe'"),
        (lambda t: t.replace("kc_test_factories:Ramp", "kc_test_factories:not_a_component"), "not a Component"),
        (lambda t: t.replace('python = "kc_test_factories:Ramp"', ""), "exactly one source key"),
        (lambda t: t.replace('python = "kc_test_factories:Ramp"',
                             'python = "kc_test_factories:Ramp"\nfmu = "x.fmu"'), "exactly one source key"),
        (lambda t: t + '\n[[connections]]\nfrom = "ramp.y"\nto = "gain.u"\n', r"'gain\.u' is driven twice"),
        (lambda t: t.replace('python = "kc_test_factories:Ramp"', "fmu = 3"), "must be a string"),
        (lambda t: t + "\n[oops\n", "not valid TOML"),
        (lambda t: t.replace("k = 3.0", "gain = 3.0"), r"'gain': kc_test_factories:Gain\(name='gain', .*unexpected"),
    ],
)
def test_toml_errors_name_the_offending_item(toml_dir, edit, message):
    with pytest.raises(SystemConfigError, match=message):
        System.from_toml(write(toml_dir, edit(GOOD)))


def test_toml_error_message_names_the_file(toml_dir):
    with pytest.raises(SystemConfigError, match=r"^system\.toml: "):
        System.from_toml(write(toml_dir, "seed = 1\n" + GOOD))


def test_toml_missing_fmu_file_names_the_resolved_path(toml_dir):
    text = """
    base_step = 0.001
    [components.actuator]
    fmu = "fmus/actuator.fmu"
    """
    with pytest.raises(SystemConfigError) as e:
        System.from_toml(write(toml_dir, text))
    assert str(toml_dir / "fmus" / "actuator.fmu") in str(e.value) and "does not exist" in str(e.value)


def test_toml_unknown_fmu_option_is_refused(toml_dir):
    text = """
    base_step = 0.001
    [components.act]
    fmu = "x.fmu"
    options = { instance = "a" }
    """
    (toml_dir / "x.fmu").write_bytes(b"")
    with pytest.raises(SystemConfigError, match=r"fmu options \['instance'\] are unknown; allowed: \['instance_name'"):
        System.from_toml(write(toml_dir, text))


def test_toml_file_missing():
    with pytest.raises(SystemConfigError, match="does not exist"):
        System.from_toml("/nonexistent/system.toml")


# -- registry ---------------------------------------------------------------------------------------


def test_registry_adds_a_source_kind_and_urls_dispatch_on_their_scheme(toml_dir):
    made = []

    def loop_source(name, value, base_dir, options):
        made.append((name, value, base_dir, dict(options)))
        return FunctionComponent(name, lambda t, h, u: [u[0]], inputs=("u",), outputs=("y",))

    from kneecosim.cosim import system as system_module

    register_source("loopback", loop_source)
    try:
        assert "loopback" in source_kinds()
        # a URL under the fmu key goes to the source registered for its scheme (how udp:// hardware plugs in)
        text = """
        base_step = 0.001
        [components.a]
        loopback = "anything"
        [components.b]
        fmu = "loopback://127.0.0.1:9000"
        options = { timeout = 0.5 }
        """
        s = System.from_toml(write(toml_dir, text))
        assert [m.name for m in s.members] == ["a", "b"]
        assert made[1] == ("b", "loopback://127.0.0.1:9000", toml_dir, {"timeout": 0.5})
        with pytest.raises(ValueError, match="already registered"):
            register_source("loopback", loop_source)
    finally:
        system_module._SOURCES.pop("loopback", None)


def test_unregistered_url_scheme_is_refused_with_the_known_kinds(toml_dir):
    text = """
    base_step = 0.001
    [components.act]
    fmu = "tcp://127.0.0.1:9000"
    """
    with pytest.raises(SystemConfigError, match=r"no component source 'tcp' is registered \(known: .*'fmu'"):
        System.from_toml(write(toml_dir, text))


def test_held_constant_input_from_toml(toml_dir):
    text = """
    base_step = 0.001
    [components.gain]
    python = "kc_test_factories:Gain"
    options = { k = 2.0 }
    inputs = { u = 1.25 }
    """
    ex = Execution(System.from_toml(write(toml_dir, text)))
    ex.initialize()
    ex.step()
    assert ex.value("gain.u") == 1.25
    assert ex.value("gain.y") == 2.5
