"""daemon.config: defaults, validation (every error names file, key path, reason), profiles."""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import yaml

from daemon import config as C
from daemon.config import Config, ConfigError, load_config, loads
from daemon.control.params import PARAM_FIELDS, ControlParams, to_px4

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "config" / "offboardd.yaml"


def write(tmp_path: Path, text: str, name: str = "bad.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# --- defaults --------------------------------------------------------------------------------


def test_builtin_defaults_are_the_documented_ones():
    cfg = load_config(None)
    assert cfg.source == C.BUILTIN_SOURCE
    assert cfg.connection.url == "udpin://0.0.0.0:14540"
    assert cfg.control.rate_hz == 50.0
    assert cfg.control.profile == "sim"
    assert cfg.failsafe.position_stale_s == 0.3
    assert cfg.failsafe.attitude_stale_s == 0.3
    assert cfg.socket.path is None
    assert set(cfg.profiles) == {"px4_default", "sim", "sim_x500", "sitl_sih_quadx", "sitl_x500"}


def test_config_is_frozen_and_profiles_read_only():
    cfg = load_config(None)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.control.rate_hz = 10  # type: ignore[misc]
    with pytest.raises(TypeError):
        cfg.profiles["x"] = ControlParams()  # type: ignore[index]


def test_builtin_profiles_values():
    cfg = load_config(None)
    assert cfg.params("px4_default") == ControlParams()  # PX4's defaults, nothing changed
    sim = cfg.params("sim")
    assert sim.hover_thrust == pytest.approx(0.49)
    assert sim.drag_lin_xy == pytest.approx(1.0)
    assert cfg.params("sitl_sih_quadx") == sim  # same physics as the built-in simulator
    x500 = cfg.params("sitl_x500")
    assert x500.hover_thrust == pytest.approx(0.60)  # PX4's 4001_gz_x500 airframe value
    assert x500.drag_lin_xy == 0.0
    sim_x500 = cfg.params("sim_x500")
    assert sim_x500.hover_thrust == pytest.approx(0.65) and sim_x500.drag_lin_xy == pytest.approx(0.3)
    assert cfg.params() is cfg.profiles["sim"]  # None -> control.profile


def test_params_unknown_name_raises_keyerror_with_hint():
    with pytest.raises(KeyError, match="did you mean 'sim'"):
        load_config(None).params("simm")


def test_empty_file_gives_defaults(tmp_path):
    cfg = load_config(write(tmp_path, "# nothing\n", "empty.yaml"))
    assert cfg.control == C.ControlConfig()
    assert cfg.source.endswith("empty.yaml")


def test_values_are_parsed_with_units(tmp_path):
    cfg = load_config(write(tmp_path, """
connection: {url: "serial:///dev/ttyAMA0:921600"}
control: {rate_hz: 100, profile: mine}
failsafe:
  geofence: {north_m: [-10, 10.5]}
socket: {path: /tmp/x.sock, mode: 0o600}
profiles:
  mine:
    extends: sitl_x500
    MPC_TILTMAX_AIR: 30
    HTE_HT_NOISE: 3.6e-3
    OFB_USE_HTE: false
""", "good.yaml"))
    assert cfg.connection.url == "serial:///dev/ttyAMA0:921600"
    assert cfg.control.rate_hz == 100.0 and isinstance(cfg.control.rate_hz, float)
    assert cfg.failsafe.geofence.north_m == (-10.0, 10.5)
    assert cfg.failsafe.geofence.east_m == C.GeofenceConfig().east_m  # untouched keys keep defaults
    assert cfg.socket.mode == 0o600
    p = cfg.params()
    assert p.tilt_max_air_rad == pytest.approx(math.radians(30))  # PX4 unit (deg) -> SI (rad)
    assert p.hte_ht_noise == pytest.approx(0.0036)  # 3.6e-3 is a number, not YAML 1.1's string
    assert p.use_hte == 0.0
    assert p.hover_thrust == pytest.approx(0.60)  # inherited from sitl_x500
    assert C.socket_path(cfg) == "/tmp/x.sock"


def test_socket_path_defaults():
    cfg = load_config(None)
    assert C.socket_path(cfg, env={"RUNTIME_DIRECTORY": "/run/offboardd-2"}) == "/run/offboardd-2/offboardd.sock"
    assert C.socket_path(cfg, env={"RUNTIME_DIRECTORY": "/run/a:/run/b"}) == "/run/a/offboardd.sock"
    assert C.socket_path(cfg, env={}) == "/run/offboardd/offboardd.sock"


def test_with_overrides():
    cfg = load_config(None)
    assert cfg.with_overrides(profile="sitl_x500").params().hover_thrust == pytest.approx(0.6)
    assert cfg.with_overrides(url="udpin://0.0.0.0:14541").connection.url == "udpin://0.0.0.0:14541"
    with pytest.raises(ConfigError, match=r"--profile: unknown profile 'x500'"):
        cfg.with_overrides(profile="x500")
    with pytest.raises(ConfigError, match=r"--connect: connection URL"):
        cfg.with_overrides(url="14540")
    steep = loads("profiles: {steep: {MPC_TILTMAX_AIR: 70}}\n", "s.yaml")
    with pytest.raises(ConfigError, match=r"profile 'steep' allows MPC_TILTMAX_AIR 70 deg, not below failsafe.tilt_max_deg 60"):
        steep.with_overrides(profile="steep")


def test_resolve_path_prefers_argument(tmp_path, monkeypatch):
    p = write(tmp_path, "control: {rate_hz: 20}\n", "a.yaml")
    assert C.resolve_path(p) == str(p)
    monkeypatch.setattr(C, "DEFAULT_PATH", str(tmp_path / "missing.yaml"))
    assert C.resolve_path(None) is None  # missing default file -> built-in defaults
    assert C.load_default(None).source == C.BUILTIN_SOURCE
    monkeypatch.setattr(C, "DEFAULT_PATH", str(p))
    assert C.resolve_path(None) == str(p)
    assert C.load_default(None).control.rate_hz == 20.0


# --- validation: each bad input -> FILE: key.path: reason ------------------------------------

BAD = [
    # (yaml, key path, words of the reason)
    ("control: {rate_hz: 5}\n", "control.rate_hz", "out of range [10, 250]"),
    ("control: {rate_hz: 251}\n", "control.rate_hz", "out of range"),
    ("control: {rate_hz: .nan}\n", "control.rate_hz", "must be finite"),
    ("control: {rate_hz: .inf}\n", "control.rate_hz", "must be finite"),
    ("control: {rate_hz: 1e999}\n", "control.rate_hz", "must be finite"),
    ("control: {rate_hz: '50'}\n", "control.rate_hz", "must be a number"),
    ("control: {rate_hz: true}\n", "control.rate_hz", "must be a number"),
    ("control: {rate_hz: null}\n", "control.rate_hz", "must not be null"),
    ("control: {rat_hz: 50}\n", "control.rat_hz", "unknown key (did you mean 'rate_hz'?)"),
    ("contrl: {rate_hz: 50}\n", "contrl", "unknown section (did you mean 'control'?)"),
    ("control: {profile: simm}\n", "control.profile", "unknown profile 'simm' (did you mean 'sim'?)"),
    ("control: [1, 2]\n", "control", "must be a mapping"),
    ("failsafe: {geofence: {north_m: [10, -10]}}\n", "failsafe.geofence.north_m", "must be below max"),
    ("failsafe: {geofence: {north_m: [1, 2, 3]}}\n", "failsafe.geofence.north_m", "[min, max] pair"),
    ("failsafe: {geofence: {north_m: [1, .nan]}}\n", "failsafe.geofence.north_m.1", "must be finite"),
    ("failsafe: {geofence: {enabled: 1}}\n", "failsafe.geofence.enabled", "true or false"),
    ("failsafe: {position_stale_s: -1}\n", "failsafe.position_stale_s", "out of range"),
    ("rc: {source: radio}\n", "rc.source", "must be one of vehicle, config"),
    ("rc: {roll: 1.5}\n", "rc.roll", "must be an integer"),
    ("rc: {roll: 2}\n", "rc.roll", "channel 2 is already used by pitch"),
    ("rc: {mode_switch_modes: [POSCTL, FLY]}\n", "rc.mode_switch_modes.1", "must be one of"),
    ("rc: {mode_switch_modes: []}\n", "rc.mode_switch_modes", "must not be empty"),
    ("log: {level: verbose}\n", "log.level", "must be one of debug, info, warning, error"),
    ("log: {format: xml}\n", "log.format", "must be one of auto, json, console"),
    ("limits: {min_altitude_m: 200}\n", "limits.min_altitude_m", "must be below max_altitude_m"),
    ("connection: {url: 'http://x'}\n", "connection.url", "must start with one of udpin://"),
    ("connection: {url: 14540}\n", "connection.url", "must be a string"),
    ("socket: {mode: 0o1777}\n", "socket.mode", "0o1777 is not a file mode"),
    ("socket: {mode: rw}\n", "socket.mode", "must be an integer"),
    ("control: {rate_hz: 50, rate_hz: 60}\n", "control.rate_hz", "duplicate key"),
    ("profiles: {a: {MPC_XY_P: -1}}\n", "profiles.a.MPC_XY_P", "out of range [0, 10]"),
    ("profiles: {a: {MPC_XY_VEL_P_ACC: -0.1}}\n", "profiles.a.MPC_XY_VEL_P_ACC", "out of range"),
    ("profiles: {a: {MPC_Z_VEL_I_ACC: .nan}}\n", "profiles.a.MPC_Z_VEL_I_ACC", "must be finite"),
    ("profiles: {a: {MPC_XY_P: fast}}\n", "profiles.a.MPC_XY_P", "must be a number"),
    ("profiles: {a: {mpc_xy_p: 1}}\n", "profiles.a.mpc_xy_p", "unknown parameter (did you mean 'MPC_XY_P'?)"),
    ("profiles: {a: {MPC_XY_PP: 1}}\n", "profiles.a.MPC_XY_PP", "unknown parameter (did you mean 'MPC_XY_P'?)"),
    ("profiles: {a: {OFB_USE_HTE: 0.5}}\n", "profiles.a.OFB_USE_HTE", "must be 0 or 1"),
    ("profiles: {a: {MPC_THR_HOVER: 0.1, MPC_THR_MIN: 0.2}}\n", "profiles.a.MPC_THR_HOVER", "MPC_THR_MIN < MPC_THR_HOVER"),
    ("profiles: {a: {extends: nope}}\n", "profiles.a.extends", "unknown profile 'nope'"),
    ("profiles: {a: {extends: a}}\n", "profiles.a.extends", "extends cycle: a -> a"),
    ("profiles: {a: {extends: b}, b: {extends: c}, c: {extends: a}}\n", "profiles.c.extends", "extends cycle: a -> b -> c -> a"),
    ("profiles: {a: {extends: 3}}\n", "profiles.a.extends", "must be a profile name"),
    ("profiles: {a: [1]}\n", "profiles.a", "must be a mapping of PX4 parameter names"),
    ("profiles: {'bad name': {}}\n", "profiles.bad name", "profile names are"),
    ("profiles: [a]\n", "profiles", "must be a mapping"),
    ("control: {profile: mine}\nprofiles: {other: {}}\n", "control.profile", "unknown profile 'mine'"),
]


@pytest.mark.parametrize("text,key,reason", BAD, ids=[k + ":" + r[:20] for _, k, r in BAD])
def test_bad_value_is_rejected_naming_file_key_and_reason(tmp_path, text, key, reason):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    assert err.file == str(path)
    assert err.key_path == key
    assert reason in err.reason
    assert str(err).startswith(f"{path}: {key}: ")
    assert err.line is not None and str(err).endswith(f"(line {err.line})")


STRUCTURAL = [
    ("control: [1, 2\n", "invalid YAML", 2),
    ("control:\n  rate_hz: 50\n bad indent: 1\n", "invalid YAML", 3),
    ("- 1\n- 2\n", "top level must be a mapping", 1),
    ("x: !!python/object/apply:os.system ['true']\n", "invalid YAML", 1),
    ("<<: {control: {rate_hz: 20}}\n", "merge keys", 1),
    ("a: &a [*a]\n", "recursive YAML alias", 1),
    ("[" * 200 + "]" * 200 + "\n", "nested deeper than", 1),
    ("control:\n  rate_hz: 5\x00\n", "control character '\\x00'", 2),
]


@pytest.mark.parametrize("text,reason,line", STRUCTURAL, ids=[r for _, r, _ in STRUCTURAL])
def test_broken_files_are_rejected_with_line(tmp_path, text, reason, line):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).startswith(f"{path}: ")
    assert reason in info.value.reason
    assert info.value.line == line


def test_alias_bomb_is_rejected_without_expanding(tmp_path):
    lines = ["a: &a [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, 9):  # 10**9 leaves once expanded
        prev = chr(ord("a") + i - 1)
        cur = chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [" + ", ".join([f"*{prev}"] * 10) + "]")
    path = write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match="alias bomb"):
        load_config(path)


def test_alias_chain_cannot_nest_deeper_than_the_limit(tmp_path):
    lines = ["a0: &a0 [1]"] + [f"a{i}: &a{i} [*a{i - 1}]" for i in range(1, 2000)]
    path = write(tmp_path, "\n".join(lines) + "\n")
    with pytest.raises(ConfigError, match="nested deeper than 32 levels once aliases are expanded"):
        load_config(path)
    ok = write(tmp_path, "failsafe:\n  geofence:\n    north_m: &box [-50, 50]\n    east_m: *box\n", "ok.yaml")
    assert load_config(ok).failsafe.geofence.east_m == (-50.0, 50.0)  # a harmless alias is fine


def test_huge_file_is_rejected(tmp_path):
    path = tmp_path / "huge.yaml"
    path.write_text("# " + "x" * (C.MAX_FILE_BYTES + 10) + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        load_config(path)


def test_unreadable_and_binary_files(tmp_path):
    with pytest.raises(ConfigError, match=r"missing\.yaml: cannot read: No such file"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bin.yaml"
    bad.write_bytes(b"control:\n  rate_hz: \xff\xfe\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path)  # a directory


def test_extends_chain_applies_in_order(tmp_path):
    cfg = load_config(write(tmp_path, """
profiles:
  base: {extends: sim, MPC_XY_P: 1.5, MPC_Z_P: 1.2}
  child: {extends: base, MPC_XY_P: 2.0}
  grandchild: {extends: child}
""", "p.yaml"))
    sim = cfg.params("sim")
    g = cfg.params("grandchild")
    assert g.xy_p == 2.0  # nearest definition wins
    assert g.z_p == 1.2  # from base
    assert g.hover_thrust == sim.hover_thrust  # from sim
    assert g.drag_lin_xy == sim.drag_lin_xy
    assert g.xy_vel_p_acc == ControlParams().xy_vel_p_acc  # PX4 default underneath
    no_extends = load_config(write(tmp_path, "profiles: {plain: {MPC_XY_P: 2}}\n", "q.yaml")).params("plain")
    assert no_extends == dataclasses.replace(ControlParams(), xy_p=2.0)  # no extends -> PX4 defaults


def test_file_profile_may_replace_a_builtin(tmp_path):
    cfg = load_config(write(tmp_path, "profiles: {sim: {extends: px4_default, MPC_THR_HOVER: 0.4}}\n"))
    assert cfg.params("sim").hover_thrust == pytest.approx(0.4)
    assert cfg.params("sitl_sih_quadx").hover_thrust == pytest.approx(0.49)  # others untouched


def test_a_bad_reload_leaves_the_old_config_untouched(tmp_path):
    good = load_config(write(tmp_path, "control: {rate_hz: 100}\n", "good.yaml"))
    before = dataclasses.asdict(good.control)
    with pytest.raises(ConfigError):
        load_config(write(tmp_path, "control: {rate_hz: 1000}\n", "bad.yaml"))
    assert dataclasses.asdict(good.control) == before


# --- the example file ------------------------------------------------------------------------


def _leaf_paths(cls: type, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    hints = typing.get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out.extend(_leaf_paths(hints[f.name], prefix + (f.name,)))
        else:
            out.append(prefix + (f.name,))
    return out


def test_example_config_validates():
    cfg = load_config(EXAMPLE)
    assert cfg.source == str(EXAMPLE)


def test_example_config_has_every_key_at_its_default():
    data = yaml.safe_load(EXAMPLE.read_text())
    defaults = load_config(None)
    missing = []
    for section, cls in C.SECTIONS.items():
        for path in _leaf_paths(cls, (section,)):
            node = data
            for part in path:
                if not isinstance(node, dict) or part not in node:
                    missing.append(".".join(path))
                    break
                node = node[part]
            else:
                value = load_config(EXAMPLE)
                for part in path:
                    value = getattr(value, part)
                expected = defaults
                for part in path:
                    expected = getattr(expected, part)
                assert value == expected, f"{'.'.join(path)} in the example is not the default"
    assert not missing, f"keys missing from config/offboardd.yaml: {missing}"
    # the example profile lists every PX4 parameter, at PX4's default
    example_profiles = data["profiles"]
    listed = next(iter(example_profiles.values()))
    assert set(PARAM_FIELDS) <= set(listed), f"missing: {set(PARAM_FIELDS) - set(listed)}"
    assert load_config(EXAMPLE).params(next(iter(example_profiles))) == ControlParams()


def test_schema_keys_cover_every_dataclass_field():
    keys = set(C.schema_keys())
    for section, cls in C.SECTIONS.items():
        for path in _leaf_paths(cls, (section,)):
            assert ".".join(path) in keys


def test_dump_round_trips(tmp_path):
    cfg = load_config(EXAMPLE)
    path = write(tmp_path, yaml.safe_dump(C.as_dict(cfg)), "dump.yaml")
    again = load_config(path)
    for name in C.SECTIONS:
        assert getattr(again, name) == getattr(cfg, name)
    for name, p in cfg.profiles.items():
        assert to_px4(again.params(name)) == pytest.approx(to_px4(p))


# --- check-config, as a process --------------------------------------------------------------


def run_check(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "daemon", "check-config", *args], capture_output=True,
                          text=True, timeout=60, cwd=cwd or REPO)


def test_check_config_valid_example_exits_0():
    r = run_check(str(EXAMPLE))
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"OK {EXAMPLE}")
    assert "profile sim" in r.stdout


@pytest.mark.parametrize("text,key,reason", [BAD[0], BAD[8], BAD[29], BAD[38]])
def test_check_config_invalid_exits_78_with_the_reason(tmp_path, text, key, reason):
    path = write(tmp_path, text)
    r = run_check(str(path))
    assert r.returncode == 78
    assert f"{path}: {key}: " in r.stderr and reason in r.stderr
    assert "Traceback" not in r.stderr
    assert r.stdout == ""


def test_check_config_broken_yaml_exits_78_without_traceback(tmp_path):
    for text in ("control: [1, 2\n", "a: &a [*a]\n", "[" * 5000 + "]" * 5000):
        r = run_check(str(write(tmp_path, text)))
        assert r.returncode == 78, r.stderr
        assert "Traceback" not in r.stderr and "bad.yaml" in r.stderr


def test_check_config_dump_is_a_valid_config(tmp_path):
    r = run_check("--dump", str(EXAMPLE))
    assert r.returncode == 0, r.stderr
    assert load_config(write(tmp_path, r.stdout, "d.yaml")).control.profile == "sim"


def test_profiles_ship_inside_an_installed_package(tmp_path):
    """Build the package as setuptools does for a wheel (build_py) and load the built-ins from it."""
    pytest.importorskip("setuptools", reason="needs setuptools in the venv to build the package: .venv/bin/pip install setuptools")
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        (src / name).write_bytes((REPO / name).read_bytes())
    subprocess.run(["cp", "-r", str(REPO / "daemon"), str(src / "daemon")], check=True)
    out = tmp_path / "lib"
    build = (
        "from setuptools.dist import Distribution\n"
        "from setuptools.config.pyprojecttoml import apply_configuration\n"
        "d = Distribution(); apply_configuration(d, 'pyproject.toml'); d.script_name = 'setup.py'\n"
        f"c = d.get_command_obj('build_py'); c.build_lib = {str(out)!r}; d.run_command('build_py')\n"
    )
    subprocess.run([sys.executable, "-W", "ignore", "-c", build], cwd=src, check=True, capture_output=True, timeout=120)
    assert sorted(p.name for p in (out / "daemon" / "profiles").glob("*.yaml")) == [
        "px4_default.yaml", "sim.yaml", "sim_x500.yaml", "sitl_sih_quadx.yaml", "sitl_x500.yaml"]
    probe = ("import daemon, daemon.config as c; cfg = c.load_config(None); "
             "print(daemon.__file__); print(sorted(cfg.profiles)); print(cfg.params('sitl_x500').hover_thrust)")
    env = dict(os.environ, PYTHONPATH=str(out))
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith(str(out))  # the built copy, not the source tree
    assert lines[1] == "['px4_default', 'sim', 'sim_x500', 'sitl_sih_quadx', 'sitl_x500']"
    assert float(lines[2]) == pytest.approx(0.6)


def test_config_type_is_what_api_md_names():
    cfg: Config = load_config(None)
    for section in ("connection", "control", "failsafe", "rc", "limits", "socket", "log", "profiles"):
        assert hasattr(cfg, section)
    for name in ("url", "system_timeout_s", "retry_backoff_max_s", "command_timeout_s"):
        assert hasattr(cfg.connection, name)
    for name in ("position_stale_s", "attitude_stale_s", "reset_jump_max_m", "loop_stall_s", "setpoint_ttl_s",
                 "tracking_error_max_m", "tracking_error_time_s", "tilt_max_deg", "battery_land_pct",
                 "link_lost_s", "rc_lost_s"):
        assert hasattr(cfg.failsafe, name)
    for name in ("north_m", "east_m", "down_m"):
        assert len(getattr(cfg.failsafe.geofence, name)) == 2
    for name in ("level", "format", "flight_log_dir"):
        assert hasattr(cfg.log, name)


@pytest.mark.parametrize("text,key,reason", [
    ("socket: {path: relative.sock}\n", "socket.path", "must be an absolute path"),
    ("socket: {path: /" + "x" * 120 + "}\n", "socket.path", "longer than 107 bytes"),
    ("failsafe: {tilt_max_deg: 40}\n", "failsafe.tilt_max_deg", "must be above MPC_TILTMAX_AIR 45 deg of profile 'sim'"),
    ("failsafe: {tilt_max_deg: 40}\ncontrol: {profile: slow}\nprofiles: {slow: {MPC_TILTMAX_AIR: 30}}\n", None, None),
])
def test_cross_section_checks(tmp_path, text, key, reason):
    path = write(tmp_path, text)
    if key is None:
        assert load_config(path).failsafe.tilt_max_deg == 40.0
        return
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key_path == key and reason in info.value.reason


# --- fuzz: a config file can only be valid or a ConfigError ------------------------------------

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_leaf = (st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats() | st.text(max_size=6)
         | st.sampled_from(["sim", "udpin://0.0.0.0:1", "POSCTL", "info", "json", "px4_default"]))
_keys = st.sampled_from(sorted(set(C.SECTIONS) | {"profiles", "extends", "rate_hz", "profile", "url", "geofence",
                                                  "north_m", "MPC_XY_P", "MPC_THR_HOVER", "level", "mode", "x"}))
_tree = st.recursive(_leaf, lambda ch: st.lists(ch, max_size=3) | st.dictionaries(_keys, ch, max_size=4),
                     max_leaves=25)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(_keys, _tree, max_size=5))
def test_fuzz_structured_configs_are_valid_or_config_error(data):
    try:
        cfg = loads(yaml.safe_dump(data), "fuzz.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml")
    else:
        assert isinstance(cfg, Config) and cfg.control.profile in cfg.profiles


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=300) | st.binary(max_size=300))
def test_fuzz_arbitrary_text_is_valid_or_config_error(text):
    try:
        loads(text, "fuzz.yaml")
    except ConfigError as exc:
        assert str(exc).startswith("fuzz.yaml")
