"""Parameter files: ROS 2 params-file YAML whose every line says unit and source.

A valve's ``config/<valve>.yaml`` is a normal ROS 2 parameters file (so
``--ros-args --params-file config/brake_valve.yaml`` works) laid out as::

    /**:
      ros__parameters:
        rate_hz: 1000.0          # [Hz] chosen: why
        physics:
          D1: 0.0261874          # [m] Appendix B: D1 = 1.031 in (upper body drawing)

Values are SI. The trailing comment of every leaf is ``[unit] source``; this
module reads values with PyYAML and units/sources from those comments, so the
documentation cannot drift from the file that is loaded.
"""

from __future__ import annotations

import math
import os
import re
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

_LEAF = re.compile(
    r"^(?P<indent>\s*)(?P<key>[A-Za-z_][\w]*)\s*:\s*(?P<value>[^#]*?)\s*#\s*\[(?P<unit>[^\]]*)\]\s*(?P<source>.*)$"
)
_KEY = re.compile(r"^(?P<indent>\s*)(?P<key>[A-Za-z_/*][\w/*]*)\s*:\s*(#.*)?$")
#: ``[unit | lo .. hi]``: a leaf's unit with an explicit plausible range
_RANGE = re.compile(r"^(?P<unit>[^|]*)\|\s*(?P<lo>\S+)\s*\.\.\s*(?P<hi>\S+)\s*$")


#: the ROS parameter namespace of a model's physical parameters
#: (``ros2 param set /brake_valve physics.D4 0.0762``)
PHYSICS = "physics"

#: a physical parameter without an explicit ``[unit | lo .. hi]`` range may lie
#: this many decades either side of its shipped (published or chosen) value,
#: with the same sign: a valve whose dimension, mass or stiffness is 100x off
#: its paper's is a different valve, and 1e30 or 1e-30 is a typing error
PLAUSIBLE_DECADES = 2


class ParameterError(ValueError):
    """A parameter file or override that cannot be used (message says why)."""


@dataclass(frozen=True)
class Parameter:
    """One documented parameter value (SI).

    ``origin`` says where the value came from (``file:line``, ``--set ...``,
    a parameter update); ``plausible`` is the shipped parameter's range
    (see :func:`plausible_range`), checked by :func:`merge` on every override.
    """

    name: str
    value: Any
    unit: str = ""
    source: str = ""
    origin: str = ""
    plausible: tuple[float, float] | None = None
    plausible_from: str = ""  # where that range comes from


@dataclass(frozen=True)
class NodeSetting:
    """A node setting every valve node has (``rate_hz``, ...): range and meaning."""

    description: str
    lower: float
    upper: float
    integer: bool = False


#: the numeric node settings, valid the same in a params file, a rig file, on
#: the command line and in a parameter update (the node declares its ROS
#: parameters from this table)
NODE_SETTINGS: dict[str, NodeSetting] = {
    "rate_hz": NodeSetting("model tick rate (Hz); the thread sleeps to absolute deadlines", 1.0, 100000.0),
    "publish_rate_hz": NodeSetting("output publish rate (Hz), at most rate_hz", 0.1, 100000.0),
    "input_timeout_s": NodeSetting("watchdog: fail-safe inputs after this long without a command (s)",
                                   0.001, 86400.0),
    "internal_publish_rate_hz": NodeSetting(
        "publish rate of the internal (non-interface) outputs (Hz); 0 = never", 0.0, 100000.0),
    "realtime_priority": NodeSetting(
        "SCHED_FIFO priority (1-99) of the real-time thread, 0 = normal scheduling; needs CAP_SYS_NICE "
        "(root or a memlock/rtprio limit), set at start only", 0.0, 99.0, integer=True),
    "max_catch_up_s": NodeSetting(
        "a real-time thread woken this far behind the wall clock jumps model time forward "
        "(state held, reported) instead of catching up (s)", 0.001, 60.0),
}
#: the text node settings of a params file (the model variant, the CAN endpoint)
TEXT_SETTINGS = ("model", "can_interface", "can_channel", "can_mapping", "can_instance")


@dataclass(frozen=True)
class BridgeSetting:
    """A ``can_bridge_node`` parameter: its default (whose type is the parameter's), meaning and range.

    Every one is read at start: the node declares them typed and read-only
    from :data:`BRIDGE_SETTINGS`, and a rig file's ``can_bridge:`` keys are
    checked against the same table (:func:`check_bridge_setting`).
    """

    default: Any
    description: str
    lower: float | None = None
    upper: float | None = None


BRIDGE_SETTINGS: dict[str, BridgeSetting] = {
    "interface": BridgeSetting("socketcan", "python-can interface (socketcan, virtual, pcan, kvaser, ...; auto: "
                               "socketcan if the channel exists, else udp_loopback, else virtual)"),
    "channel": BridgeSetting("vcan0", "python-can channel (vcan0, can0, PCAN_USBBUS1, ...)"),
    "mapping_file": BridgeSetting("", "valve instances -> frames (default: config/can_bridge.yaml)"),
    "dbc_file": BridgeSetting("", "DBC file (default: the mapping file's dbc:)"),
    "namespaces": BridgeSetting([""], "only these instances (default: every instance of the mapping)"),
    "fd": BridgeSetting(False, "open the bus CAN FD capable"),
    "bitrate": BridgeSetting(0, "bit rate for interfaces that set it (0: leave as configured)", 0, 10_000_000),
    "diagnostics_period_s": BridgeSetting(1.0, "period of /diagnostics (s)", 0.01, 3600.0),
    "backoff_max_s": BridgeSetting(5.0, "longest wait between reconnect attempts (s)", 0.01, 3600.0),
    "niceness": BridgeSetting(0, "added to this process's nice value: > 0 lets a flooded bridge slow down itself "
                              "rather than the valve nodes on a busy CPU", -20, 19),
    "topics": BridgeSetting("vector", "vector: /<ns>/commands and /<ns>/outputs (sensor_msgs/JointState, this "
                            "package's valve nodes); scalar: one topic per signal"),
}
#: the values ``topics`` may take
BRIDGE_TOPICS = ("vector", "scalar")


def check_bridge_setting(name: str, value: Any, origin: str = "") -> Any:
    """``value`` as the type of the bridge parameter ``name`` (an integral number for an integer one), or
    ParameterError: unknown name, wrong type, outside the range."""
    at = f"{origin}: " if origin else ""
    spec = BRIDGE_SETTINGS.get(name)
    if spec is None:
        raise ParameterError(f"{at}unknown can_bridge_node parameter {name!r}; valid: {', '.join(BRIDGE_SETTINGS)}")
    kind = type(spec.default)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind is float and number:
        value = float(value)
    elif kind is int and number and float(value).is_integer():
        value = int(value)
    elif kind is list and isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        value = list(value)
    elif kind is list or not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ParameterError(f"{at}{name} must be {kind.__name__}, got {value!r}")
    if spec.lower is not None and spec.upper is not None and not spec.lower <= value <= spec.upper:
        raise ParameterError(f"{at}{name} = {value!r} is outside [{spec.lower:g}, {spec.upper:g}]")
    if name == "topics" and value not in BRIDGE_TOPICS:
        raise ParameterError(f"{at}topics must be one of {', '.join(BRIDGE_TOPICS)}, got {value!r}")
    return value


# -- YAML: one reader for every file and --set value ----------------------------------
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
_BOOL = "tag:yaml.org,2002:bool"
_INT_RE = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT_RE = re.compile(r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
                       r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$")
#: what YAML 1.1 (PyYAML's default) would read as a number and ROS reads as text
_YAML11_NUMBER = re.compile(r"^[-+]?(?:[0-9_]*\.?[0-9_]*(?:[eE][-+]?[0-9_]+)?|[0-9_]+(?::[0-5]?[0-9])+(?:\.[0-9_]*)?)$")


class YamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 core-schema numbers and booleans.

    YAML 1.1 reads ``1e30`` as a string (its floats need a dot) but
    ``0.00_5`` as 0.005, ``1:30`` as 90 and ``017`` as 15; ROS's own params
    parser (rcl) reads ``1e30`` as a number and the others as text. So here:
    ``1e30`` is a float; digit separators, sexagesimal and ``0``-prefixed
    octal are not numbers (and :func:`check_numeric` says why when one is
    given where a number belongs); booleans are ``true``/``false`` only.
    """


YamlLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (_INT, _FLOAT, _BOOL)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
YamlLoader.add_implicit_resolver(_BOOL, re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
YamlLoader.add_implicit_resolver(_INT, _INT_RE, list("-+0123456789"))
YamlLoader.add_implicit_resolver(_FLOAT, _FLOAT_RE, list("-+0123456789."))


def _construct_int(loader: yaml.SafeLoader, node: yaml.Node) -> int:
    text = loader.construct_scalar(node)
    try:
        if not _INT_RE.match(text):
            raise ValueError
        return int(text[2:], 8) if text.startswith("0o") else int(text, 16 if text.startswith("0x") else 10)
    except ValueError:
        raise yaml.constructor.ConstructorError(None, None, f"{text!r} is not an integer", node.start_mark) from None


def _construct_float(loader: yaml.SafeLoader, node: yaml.Node) -> float:
    text = loader.construct_scalar(node)
    special = {".inf": math.inf, "+.inf": math.inf, "-.inf": -math.inf, ".nan": math.nan}
    if text.lower() in special:
        return special[text.lower()]
    if _FLOAT_RE.match(text) or re.match(r"^[-+]?[0-9]+$", text):
        return float(text)
    raise yaml.constructor.ConstructorError(None, None, f"{text!r} is not a number", node.start_mark)


YamlLoader.add_constructor(_INT, _construct_int)
YamlLoader.add_constructor(_FLOAT, _construct_float)


def load_yaml(text: str, where: str) -> tuple[Any, dict[tuple[str, ...], int]]:
    """Parse ``text`` with :class:`YamlLoader`; also return the line of every mapping key.

    ``lines[("rig", "valves", "0", "rate_hz")]`` is the 1-based line of that
    key (list items are numbered). Raises :class:`ParameterError`.
    """
    try:
        root = yaml.compose(text, Loader=YamlLoader)
        doc = yaml.load(text, Loader=YamlLoader)  # noqa: S506 (YamlLoader is a SafeLoader)
    except yaml.YAMLError as exc:
        raise ParameterError(f"{where}: not valid YAML: {' '.join(str(exc).split())}") from None
    except RecursionError:
        raise ParameterError(f"{where}: not valid YAML: nested too deeply") from None
    lines: dict[tuple[str, ...], int] = {}
    seen: set[int] = set()
    stack: list[tuple[Any, tuple[str, ...]]] = [(root, ())] if root is not None else []
    while stack:
        node, path = stack.pop()
        if id(node) in seen:  # an alias: walked once
            continue
        seen.add(id(node))
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                kpath = (*path, str(key.value) if isinstance(key, yaml.ScalarNode) else "?")
                lines.setdefault(kpath, key.start_mark.line + 1)
                stack.append((value, kpath))
        elif isinstance(node, yaml.SequenceNode):
            for i, item in enumerate(node.value):
                lines.setdefault((*path, str(i)), item.start_mark.line + 1)
                stack.append((item, (*path, str(i))))
    return doc, lines


def parse_scalar(raw: str, where: str) -> Any:
    """One YAML value as :class:`YamlLoader` reads it (``--set`` values)."""
    doc, _ = load_yaml(raw, where)
    return doc


def read_text(path: Path) -> str:
    """A UTF-8 text file (a leading BOM dropped); ParameterError naming the line of a bad byte."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ParameterError(f"{path}: {exc.strerror or exc}") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ParameterError(f"{path}:{line}: not UTF-8 text (byte 0x{data[exc.start]:02x})") from None


def config_dir() -> Path:
    """Directory holding the shipped ``config/*.yaml`` files.

    Search order: ``$VALVE_EMULATORS_CONFIG_DIR``; the source checkout (the
    package imported from a repo or an editable install); the pip/colcon data
    directory ``<prefix>/share/valve_emulators/config``; the ament index.
    """
    env = os.environ.get("VALVE_EMULATORS_CONFIG_DIR")
    candidates: list[Path] = [Path(env)] if env else []
    candidates.append(Path(__file__).resolve().parent.parent / "config")
    candidates.append(Path(sys.prefix) / "share" / "valve_emulators" / "config")
    try:  # a colcon/apt install
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory("valve_emulators")) / "config")
    except Exception:
        pass
    for cand in candidates:
        if cand.is_dir() and any(cand.glob("*.yaml")):
            return cand
    raise ParameterError("cannot find the valve_emulators config directory; set VALVE_EMULATORS_CONFIG_DIR")


def _annotations(text: str) -> dict[str, tuple[str, str]]:
    """Map dotted key path -> (unit, source) from the trailing comments."""
    out: dict[str, tuple[str, str]] = {}
    stack: list[tuple[int, str]] = []
    for line in text.splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        m = _LEAF.match(line)
        k = m or _KEY.match(line)
        if not k:
            continue
        indent = len(k.group("indent"))
        while stack and stack[-1][0] >= indent:
            stack.pop()
        path = ".".join([s for _, s in stack] + [k.group("key")])
        if m:
            out[path] = (m.group("unit").strip(), m.group("source").strip())
        else:
            stack.append((indent, k.group("key")))
    return out


def _ros_parameters(doc: Any, path: Path) -> tuple[dict, tuple[str, ...]]:
    """Return (ros__parameters mapping, its key path) of a params document."""
    if not isinstance(doc, dict):
        raise ParameterError(f"{path}: expected a mapping at the top level")
    sections = [k for k, body in doc.items() if isinstance(body, dict) and "ros__parameters" in body]
    if not sections:
        return doc, ()  # a plain mapping (override files may be flat)
    if len(sections) > 1 or len(doc) > 1:
        raise ParameterError(f"{path}: holds {sorted(map(str, doc))} at the top level; give one node's "
                             "section ('/**:' then 'ros__parameters:') per file")
    node_key = sections[0]
    params = doc[node_key]["ros__parameters"]
    extra = set(doc[node_key]) - {"ros__parameters"}
    if extra:
        raise ParameterError(f"{path}: {sorted(map(str, extra))} beside ros__parameters (put them inside it)")
    if params is None:
        params = {}
    if not isinstance(params, dict):
        raise ParameterError(f"{path}: ros__parameters must be a mapping")
    return params, (str(node_key), "ros__parameters")


def _short(path: Path) -> str:
    """``config/<file>`` for a shipped file, else the path as given."""
    try:
        if path.resolve().parent == config_dir().resolve():
            return f"config/{path.name}"
    except ParameterError:
        pass
    return str(path)


def _parse_range(unit: str, where: str) -> tuple[str, tuple[float, float] | None]:
    m = _RANGE.match(unit)
    if not m:
        return unit.strip(), None
    try:
        lo, hi = float(m.group("lo")), float(m.group("hi"))
    except ValueError:
        raise ParameterError(f"{where}: range must be '[unit | lo .. hi]', got [{unit}]") from None
    if not lo <= hi:
        raise ParameterError(f"{where}: range [{lo:g}, {hi:g}] is empty")
    return m.group("unit").strip(), (lo, hi)


def plausible_range(value: Any) -> tuple[float, float] | None:
    """The default plausible range of a shipped value (:data:`PLAUSIBLE_DECADES`).

    A scalar: ``PLAUSIBLE_DECADES`` decades either side, same sign. A table:
    every entry within that many decades of the table's largest magnitude (and
    not negative if no shipped entry is). None for 0 (a range must be given).
    """
    f = 10.0 ** PLAUSIBLE_DECADES
    if isinstance(value, list):
        nums = [float(v) for v in value if isinstance(v, (int, float)) and not isinstance(v, bool)]
        big = max((abs(v) for v in nums), default=0.0)
        if big == 0.0 or not math.isfinite(big):
            return None
        return (0.0 if min(nums) >= 0.0 else -big * f, big * f)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or value == 0 or not math.isfinite(value):
        return None
    v = float(value)
    return (v / f, v * f) if v > 0 else (v * f, v / f)


def check_setting(name: str, value: Any, origin: str = "") -> float:
    """A node setting (:data:`NODE_SETTINGS`) as a float in its range, or ParameterError."""
    at = f"{origin}: " if origin else ""
    spec = NODE_SETTINGS.get(name)
    if spec is None:
        raise ParameterError(f"{at}unknown node setting {name!r}; valid: {', '.join(NODE_SETTINGS)}")
    try:
        v = check_numeric(name, value, origin)
    except ParameterError as exc:
        raise ParameterError(f"{exc}; valid: a number in [{spec.lower:g}, {spec.upper:g}]") from None
    if not spec.lower <= v <= spec.upper:
        raise ParameterError(f"{at}{name} = {v:g} is outside [{spec.lower:g}, {spec.upper:g}] ({spec.description})")
    if spec.integer and v != int(v):
        raise ParameterError(f"{at}{name} = {v:g} must be a whole number in [{spec.lower:g}, {spec.upper:g}]")
    return v


@dataclass
class ParameterFile:
    """The contents of one parameters file: node settings and physical parameters.

    Every node setting is checked (:func:`check_setting`; ``model`` and the
    ``can_*`` settings must be text); any other key outside ``physics:`` is an
    error, so a physical parameter put at the wrong level is never ignored.
    Each value's ``origin`` is ``file:line``. A comment ``[unit | lo .. hi]``
    gives a physical parameter its plausible range; otherwise
    :func:`plausible_range` of its value.
    """

    path: Path | None
    node: dict[str, Parameter]
    model: dict[str, Parameter]

    @classmethod
    def load(cls, path: str | os.PathLike) -> ParameterFile:
        path = Path(path)
        try:
            st = path.stat()
            key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
        except OSError:
            key = None
        if key is not None and key in _LOADED:
            pf = _LOADED[key]
            return cls(pf.path, dict(pf.node), dict(pf.model))
        pf = cls._read(path)
        if key is not None:
            if len(_LOADED) > 64:
                _LOADED.clear()
            _LOADED[key] = pf
        return cls(pf.path, dict(pf.node), dict(pf.model))

    @classmethod
    def _read(cls, path: Path) -> ParameterFile:
        text = read_text(path)
        doc, lines = load_yaml(text, str(path))
        if doc is None:
            doc = {}
        params, prefix = _ros_parameters(doc, path)
        notes = _annotations(text)
        dotted = ".".join(prefix) + "." if prefix else ""
        short = _short(path)

        def origin(*keys: str) -> str:
            line = lines.get((*prefix, *keys))
            return f"{short}:{line}" if line else short

        node: dict[str, Parameter] = {}
        model: dict[str, Parameter] = {}
        for key, value in params.items():
            key = str(key)
            if key == PHYSICS:
                if value is None:
                    continue
                if not isinstance(value, dict):
                    raise ParameterError(f"{origin(key)}: '{PHYSICS}' must be a mapping of name: value")
                for mkey, mval in value.items():
                    mkey = str(mkey)
                    where = origin(key, mkey)
                    unit, source = notes.get(f"{dotted}{PHYSICS}.{mkey}", ("", ""))
                    unit, explicit = _parse_range(unit, where)
                    if explicit is not None:
                        plausible, why = explicit, f"given at {where}"
                    else:
                        plausible = plausible_range(mval)
                        shown = f"{mval:g} {unit}" if isinstance(mval, (int, float)) else "the table's largest entry"
                        why = f"{PLAUSIBLE_DECADES} decades either side of {shown} at {where}"
                    model[mkey] = Parameter(mkey, mval, unit, source, where, plausible, why)
            elif key in NODE_SETTINGS:
                unit, source = notes.get(f"{dotted}{key}", ("", ""))
                node[key] = Parameter(key, check_setting(key, value, origin(key)), unit, source, origin(key))
            elif key in TEXT_SETTINGS:
                if not isinstance(value, str):
                    raise ParameterError(f"{origin(key)}: {key} must be text, got {value!r}")
                unit, source = notes.get(f"{dotted}{key}", ("", ""))
                node[key] = Parameter(key, value, unit, source, origin(key))
            else:
                raise ParameterError(
                    f"{origin(key)}: unknown node setting {key!r} (a physical parameter goes under "
                    f"'{PHYSICS}:'); valid here: {PHYSICS}, {', '.join([*NODE_SETTINGS, *TEXT_SETTINGS])}")
        return cls(path, node, model)


#: parsed files by (path, mtime, size): models load their shipped file at every creation
_LOADED: dict[tuple[str, int, int], ParameterFile] = {}


def parse_assignments(items: Iterable[str]) -> dict[str, Parameter]:
    """Parse ``name=value`` strings (``--set``); values are YAML (:class:`YamlLoader`).

    Each value is a :class:`Parameter` whose ``origin`` is ``--set name=value``.
    """
    out: dict[str, Parameter] = {}
    for item in items:
        where = f"--set {item}"
        if "=" not in item:
            raise ParameterError(f"--set expects name=value, got {item!r}")
        name, _, raw = item.partition("=")
        name = name.strip()
        if name.startswith(PHYSICS + "."):
            name = name[len(PHYSICS) + 1:]
        if not name:
            raise ParameterError(f"{where}: no parameter name before '='")
        if name in out:
            raise ParameterError(f"{where}: {name} is set twice")
        out[name] = Parameter(name, parse_scalar(raw, where), origin=where)
    return out


def check_numeric(name: str, value: Any, origin: str = "") -> float:
    """Return ``value`` as a finite float or raise :class:`ParameterError`."""
    at = f"{origin}: " if origin else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        hint = ""
        if isinstance(value, str) and _YAML11_NUMBER.match(value.strip()) and any(c.isdigit() for c in value):
            hint = " (digit separators '_', sexagesimal 'a:b' and leading-zero octal are not read as numbers)"
        raise ParameterError(f"{at}parameter {name!r} must be a number, got {value!r}{hint}")
    value = float(value)
    if not math.isfinite(value):
        raise ParameterError(f"{at}parameter {name!r} must be finite, got {value!r}")
    return value


def check_value(base: Parameter, value: Any, *, what: str, origin: str = "") -> Any:
    """``value`` for the parameter ``base`` describes, checked, or ParameterError.

    A number where ``base`` is a number, a list of numbers where it is a table;
    finite; inside ``base.plausible`` (for a table: every entry).
    """
    at = f"{origin}: " if origin else ""
    name = base.name
    if isinstance(base.value, list):
        if not isinstance(value, (list, tuple)) or not value:
            raise ParameterError(f"{at}{what} parameter {name} is a table: give a non-empty list of numbers, "
                                 f"got {value!r}")
        values = [check_numeric(f"{name}[{i}]", v, origin) for i, v in enumerate(value)]
    else:
        if isinstance(value, (list, tuple)):
            raise ParameterError(f"{at}{what} parameter {name} is one number, got a list")
        values = [check_numeric(name, value, origin)]
    if base.plausible is not None:
        lo, hi = base.plausible
        for i, v in enumerate(values):
            if not lo <= v <= hi:
                label = f"{name}[{i}]" if isinstance(base.value, list) else name
                why = base.plausible_from or "shipped"
                raise ParameterError(f"{at}{what} parameter {label} = {v:g} {base.unit} is outside its plausible "
                                     f"range [{lo:g}, {hi:g}] {base.unit} ({why})")
    return values if isinstance(base.value, list) else values[0]


def merge(base: Mapping[str, Parameter], overrides: Mapping[str, Any], *, what: str,
          origin: str = "") -> dict[str, Parameter]:
    """Apply ``overrides`` (plain values or :class:`Parameter`) to documented ``base`` parameters.

    Each value is checked against its base (:func:`check_value`); the error
    names the override's origin (its own, else ``origin``).
    """
    out = dict(base)
    for name, value in overrides.items():
        where = origin
        if isinstance(value, Parameter):
            where = value.origin or origin
            value = value.value
        if name not in base:
            valid = ", ".join(sorted(base))
            at = f"{where}: " if where else ""
            raise ParameterError(f"{at}unknown {what} parameter {name!r}; valid: {valid}")
        old = base[name]
        checked = check_value(old, value, what=what, origin=where)
        out[name] = Parameter(name, checked, old.unit, old.source + " [overridden]", where or old.origin,
                              old.plausible, old.plausible_from)
    return out
