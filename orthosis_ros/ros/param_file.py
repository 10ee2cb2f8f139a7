"""A ros2 params file checked against the nodes' :class:`~orthosis_ros.ros.params.ParamSpec`
tables before anything starts.

rclpy finds a bad parameter only when a node declares it, inside a running process: a
malformed file or a missing one is an ``RCLError`` from ``rclpy.init``, a value out of range an
``InvalidParameterValueException``, each with a traceback, and a misspelt key is silently
ignored (the default is used). Here the file is read as rcl reads it
(``rcl_yaml_param_parser``: node keys down to ``ros__parameters``, nested maps flattened to
dotted names, a plain scalar typed bool / integer / double / string by the same rules, quoted
scalars always strings) and every value is checked against the table of the node it applies
to, before ``rclpy.init`` and before any process is spawned:

- YAML syntax (line and column);
- the layout (``node: ros__parameters: name: value``);
- unknown node names and unknown parameters, naming the nearest valid one (difflib);
- types as rclpy enforces them (a double parameter refuses ``100``: write ``100.0``) and the
  tables' ranges and choices;
- cross-field rules on the values the node will run with (defaults, then the files in order,
  then the command-line overrides): :data:`CROSS_FIELD_RULES`, such as ``rate_hz *
  cycle_time_s`` being a whole number of ticks.

A problem is a :class:`ConfigError`, whose text is one line naming the file (and line), the
node and key, the value and what is allowed. The programs print it and exit with
:data:`EXIT_STATUS` (2): :func:`check_node_arguments` for a node process
(:func:`orthosis_ros.ros.spin.run_node`), :func:`check_system` for ``orthosis bringup`` and the
launch file.
"""

from __future__ import annotations

import ast
import difflib
import importlib
import importlib.util
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

from .params import ParamSpec

__all__ = ["EXIT_STATUS", "ConfigError", "Value", "ParamsFile", "BUILTIN_SPECS",
           "CROSS_FIELD_RULES", "resolve_scalar", "load_params_file", "node_key_matches",
           "check_value", "check_params_file", "effective_values", "check_cross_fields",
           "check_system", "RosArguments", "parse_ros_arguments", "check_node_arguments",
           "module_specs"]

#: exit status of a program refusing its configuration (as argparse's usage errors)
EXIT_STATUS = 2
PARAMS_KEY = "ros__parameters"

#: parameters every rclpy node declares itself (Jazzy)
BUILTIN_SPECS: dict[str, ParamSpec] = {
    "use_sim_time": ParamSpec(False, "use /clock"),
    "start_type_description_service": ParamSpec(True, "type description service"),
}


class ConfigError(ValueError):
    """A configuration problem; ``str()`` is one line (file, node, key, value, allowed)."""


@dataclass(frozen=True)
class Value:
    """A parameter value and where it came from (``source``: a file path, or a label such as
    ``"command line"``; ``line``: 1-based line in that file, 0 if none)."""

    value: Any
    source: str
    line: int = 0

    def where(self) -> str:
        return f"{self.source}:{self.line}" if self.line else self.source


@dataclass
class ParamsFile:
    """A parsed params file: ``sections`` is ``[(node key, line, {name: Value})]`` in file
    order, the node key normalised as rcl does (``/`` + the nested keys joined by ``/``)."""

    path: str
    sections: list[tuple[str, int, dict[str, Value]]] = field(default_factory=list)


# --- scalars as rcl types them ---------------------------------------------------------------

_TRUE = {"Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"}
_FALSE = {"N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"}
_YAML_INF_NAN = {".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan}
_YAML_INF_NAN.update({s + k: (-math.inf if s == "-" else math.inf)
                      for s in ("", "+", "-") for k in (".inf", ".Inf", ".INF")})
# strtol(value, &end, 0) consuming the whole text: hex, octal (leading 0) or decimal
_C_INT = re.compile(r"[ \t\n\v\f\r]*([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)\Z")
# strtod consuming the whole text (decimal, inf/infinity, nan; hex floats are left out)
_C_FLOAT = re.compile(r"[ \t\n\v\f\r]*[+-]?((\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|inf(inity)?|nan)\Z",
                      re.IGNORECASE)
_INT64 = (-2**63, 2**63 - 1)


def resolve_scalar(text: str, quoted: bool) -> Any:
    """The value rcl's parser gives a scalar: a quoted one is a string; a plain one is a bool
    (``true``, ``yes``, ``on``, ... as rcl lists them), else an integer if ``strtol(.., 0)``
    reads all of it, else a double if ``strtod`` does (and ``.inf``/``.nan``), else a string.

    Raises
    ------
    ValueError
        For an empty plain scalar (rcl: "No value").
    """
    if quoted:
        return text
    if text == "":
        raise ValueError("no value")
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    m = _C_INT.match(text)
    if m:
        sign, digits = m.groups()
        base = 16 if digits[:2] in ("0x", "0X") else 8 if len(digits) > 1 and digits[0] == "0" \
            else 10
        number = int(digits, base) * (-1 if sign == "-" else 1)
        if _INT64[0] <= number <= _INT64[1]:
            return number  # out of int64: strtol sets ERANGE and rcl tries a double
    if text in _YAML_INF_NAN:
        return _YAML_INF_NAN[text]
    if _C_FLOAT.match(text):
        number = float(text)
        if not math.isinf(number) or "inf" in text.lower():
            return number  # an overflow to inf is ERANGE in strtod: a string then
    return text


def _type_name(value) -> str:
    if isinstance(value, bool):
        return "a bool"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a double"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    return type(value).__name__


def _show(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value)


# --- reading the file ------------------------------------------------------------------------

def _scalar(node: yaml.Node, path: str, what: str) -> Any:
    line = node.start_mark.line + 1
    if not isinstance(node, yaml.ScalarNode):
        raise ConfigError(f"{path}:{line}: {what}: expected a value, got a "
                          f"{'map' if isinstance(node, yaml.MappingNode) else 'list'}")
    try:
        return resolve_scalar(node.value, node.style in ("'", '"'))
    except ValueError as exc:
        raise ConfigError(f"{path}:{line}: {what}: {exc}") from None


def _key(node: yaml.Node, path: str) -> str:
    if not isinstance(node, yaml.ScalarNode) or node.value == "":
        raise ConfigError(f"{path}:{node.start_mark.line + 1}: a key must be a plain name")
    return node.value


def _flatten(mapping: yaml.MappingNode, path: str, node_key: str, prefix: str,
             out: dict[str, Value]) -> None:
    for k, v in mapping.value:
        name = prefix + _key(k, path)
        line = k.start_mark.line + 1
        if isinstance(v, yaml.MappingNode):
            _flatten(v, path, node_key, name + ".", out)
            continue
        what = f"{node_key.lstrip('/')}.{name}"
        if isinstance(v, yaml.SequenceNode):
            items = [_scalar(item, path, what) for item in v.value]
            if len({_type_name(i) for i in items}) > 1:
                raise ConfigError(f"{path}:{line}: {what}: an array mixes types "
                                  f"({', '.join(sorted({_type_name(i) for i in items}))})")
            out[name] = Value(items, path, line)
        else:
            out[name] = Value(_scalar(v, path, what), path, line)


def load_params_file(path: str | Path) -> ParamsFile:
    """Parse a ros2 params file as rcl does, keeping each value's line.

    Raises
    ------
    ConfigError
        Missing or unreadable file, YAML syntax, or not the ``node: ros__parameters: ...``
        layout.
    """
    path = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such params file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a params file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the params file "
                          f"({getattr(exc, 'strerror', None) or exc})") from None
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"{path}:{mark.line + 1}:{mark.column + 1}" if mark else path
        problem = " ".join(str(exc.problem or exc.context or "invalid YAML").split())
        if exc.context and exc.context_mark and exc.problem_mark \
                and exc.context_mark.line != exc.problem_mark.line:
            problem += f" ({exc.context} at line {exc.context_mark.line + 1})"
        raise ConfigError(f"{where}: YAML syntax error: {problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: YAML syntax error: {' '.join(str(exc).split())}") from None
    out = ParamsFile(path)
    if root is None:
        return out
    if not isinstance(root, yaml.MappingNode):
        raise ConfigError(f"{path}:{root.start_mark.line + 1}: expected a map of node names "
                          f"('<node>: {PARAMS_KEY}: <name>: <value>')")

    def walk(mapping: yaml.MappingNode, names: list[str]) -> None:
        for k, v in mapping.value:
            key = _key(k, path)
            line = k.start_mark.line + 1
            if key == PARAMS_KEY:
                if not names:
                    raise ConfigError(f"{path}:{line}: {PARAMS_KEY} with no node name above "
                                      "it")
                node_key = "/".join(names)
                node_key = node_key if node_key.startswith("/") else "/" + node_key
                params: dict[str, Value] = {}
                if isinstance(v, yaml.MappingNode):
                    _flatten(v, path, node_key, "", params)
                elif not (isinstance(v, yaml.ScalarNode) and v.value == ""):
                    raise ConfigError(f"{path}:{line}: {node_key.lstrip('/')}.{PARAMS_KEY}: "
                                      "expected a map of parameter names to values")
                out.sections.append((node_key, line, params))
            elif isinstance(v, yaml.MappingNode):
                walk(v, names + [key])
            else:
                hint = ""
                near = [n for n in names if difflib.get_close_matches(n, [PARAMS_KEY], 1, 0.6)]
                if near:
                    hint = f" ({near[0]!r}: did you mean {PARAMS_KEY}?)"
                elif not names:
                    hint = f" (a node name needs '{PARAMS_KEY}:' below it)"
                raise ConfigError(f"{path}:{line}: {'/'.join(names + [key])}: a value before "
                                  f"{PARAMS_KEY}{hint}")

    walk(root, [])
    return out


# --- which sections apply to a node -----------------------------------------------------------

def node_key_matches(key: str, fqn: str) -> bool:
    """Whether the params-file node key ``key`` applies to the node ``fqn`` (``/ns/name``):
    ``*`` stands for one name, ``**`` for any number (``/**`` is every node)."""
    pattern = [t for t in key.split("/") if t]
    tokens = [t for t in fqn.split("/") if t]

    def match(i: int, j: int) -> bool:
        if i == len(pattern):
            return j == len(tokens)
        if pattern[i] == "**":
            return any(match(i + 1, k) for k in range(j, len(tokens) + 1))
        return j < len(tokens) and pattern[i] in ("*", tokens[j]) and match(i + 1, j + 1)

    return match(0, 0)


def _has_wildcard(key: str) -> bool:
    return any(t in ("*", "**") for t in key.split("/"))


# --- values against the tables ---------------------------------------------------------------

def check_value(node: str, name: str, value: Value, spec: ParamSpec) -> None:
    """Type (as rclpy enforces it), range and choices of one value.

    Raises
    ------
    ConfigError
        ``<where>: <node>.<name>: <value> ...; allowed: <what>``.
    """
    v = value.value
    problem = None
    want = spec.default
    if isinstance(want, bool):
        if not isinstance(v, bool):
            problem = f"is {_type_name(v)}"
    elif isinstance(want, int):
        if isinstance(v, bool) or not isinstance(v, int):
            problem = f"is {_type_name(v)}"
    elif isinstance(want, float):
        if isinstance(v, int) and not isinstance(v, bool):
            problem = f"is an integer (rclpy refuses it for a double: write {float(v)!r})"
        elif not isinstance(v, float):
            problem = f"is {_type_name(v)}"
    elif isinstance(want, str):
        if not isinstance(v, str):
            problem = f"is {_type_name(v)} (quote it to make it a string)"
    elif isinstance(want, list) and not isinstance(v, list):
        problem = f"is {_type_name(v)}"
    if problem is None and spec.lo is not None and not (spec.lo <= v <= spec.hi):
        problem = "is outside the range"
    if problem is None and spec.choices is not None and v not in spec.choices:
        problem = "is not an allowed choice"
    if problem is not None:
        raise ConfigError(f"{value.where()}: {node}.{name}: {_show(v)} {problem}; "
                          f"allowed: {spec.allowed()}")


def _file_value_rules(node: str, name: str, value: Value) -> None:
    from ..core.device import NO_DEVICE, is_no_device

    v = value.value
    # device_file also takes "none": the orthosis's mass left out (core.device.NO_DEVICE)
    optional = name == "device_file"
    if optional and isinstance(v, str) and is_no_device(v):
        return
    if name.endswith("_file") and isinstance(v, str) and v and not Path(v).is_file():
        raise ConfigError(f"{value.where()}: {node}.{name}: {v!r}: no such file; allowed: an "
                          "existing file, or '' for the default in config/"
                          + (f", or {NO_DEVICE!r} to leave the orthosis's mass out"
                             if optional else ""))


def _unknown(where: str, what: str, name: str, candidates: Iterable[str], value=None) -> str:
    candidates = sorted(candidates)
    near = difflib.get_close_matches(name, candidates, n=1, cutoff=0.6)
    shown = "" if value is None else f" (value {_show(value)})"
    hint = f"did you mean {near[0]}?" if near else f"known: {', '.join(candidates)}"
    return f"{where}: unknown {what} {name!r}{shown}; {hint}"


def check_params_file(params: ParamsFile, tables: Mapping[str, Mapping[str, ParamSpec]],
                      fqns: Mapping[str, str] | None = None, *,
                      unknown_nodes: bool = True) -> None:
    """Check every section of ``params`` against the tables of the nodes it applies to.

    ``tables``: node name -> its ParamSpec table (the builtin parameters are added);
    ``fqns``: node name -> fully qualified name (default ``/<name>``). A section naming no
    node is an error when ``unknown_nodes`` (a system's file); a wildcard section's key must
    be a parameter of at least one node it applies to, and is checked against each of them.

    Raises
    ------
    ConfigError
        On the first problem, one line.
    """
    fqns = {name: (fqns or {}).get(name, "/" + name) for name in tables}
    for key, line, values in params.sections:
        applies = [name for name in tables if node_key_matches(key, fqns[name])]
        if not applies:
            if unknown_nodes and not _has_wildcard(key):
                raise ConfigError(_unknown(f"{params.path}:{line}", "node",
                                           key.lstrip("/"), [n for n in tables]))
            continue
        label = key.lstrip("/") if _has_wildcard(key) else applies[0]
        for name, value in values.items():
            specs = [dict(BUILTIN_SPECS, **tables[node]).get(name) for node in applies]
            if all(s is None for s in specs):
                known = set(BUILTIN_SPECS).union(*(tables[node] for node in applies))
                raise ConfigError(_unknown(value.where(), f"parameter of {label}", name,
                                           known, value.value))
            for node, spec in zip(applies, specs):
                if spec is not None:
                    check_value(node, name, value, spec)
                    _file_value_rules(node, name, value)


def effective_values(node: str, specs: Mapping[str, ParamSpec], files: Sequence[ParamsFile],
                     overrides: Mapping[str, Value] | None = None,
                     fqn: str | None = None) -> dict[str, Value]:
    """What the node will run with: each spec's default, then every file section applying to
    it (in order), then ``overrides``."""
    fqn = fqn or "/" + node
    out = {name: Value(spec.default, "default") for name, spec in specs.items()}
    for params in files:
        for key, _line, values in params.sections:
            if node_key_matches(key, fqn):
                out.update({k: v for k, v in values.items() if k in specs})
    out.update({k: v for k, v in (overrides or {}).items() if k in specs})
    return out


# --- cross-field rules -----------------------------------------------------------------------

def _whole_ticks(p: Mapping[str, Any]) -> str | None:
    ticks = p["rate_hz"] * p["cycle_time_s"]
    if ticks >= 1 and abs(ticks - round(ticks)) <= 1e-6:
        return None
    return (f"rate_hz x cycle_time_s = {p['rate_hz']!r} x {p['cycle_time_s']!r} = {ticks:.6g} "
            "ticks per cycle; allowed: a whole number of ticks (the tick grid must repeat "
            "every cycle)")


def _warn_above_stop(p: Mapping[str, Any]) -> str | None:
    if p["dbm_warn_m"] >= p["dbm_margin_m"]:
        return None
    return (f"dbm_warn_m = {p['dbm_warn_m']!r} is below dbm_margin_m = {p['dbm_margin_m']!r}; "
            "allowed: dbm_warn_m >= dbm_margin_m (the warning comes before the stop)")


def _angle_range(p: Mapping[str, Any]) -> str | None:
    if p["knee_angle_min_rad"] < p["knee_angle_max_rad"]:
        return None
    return (f"knee_angle_min_rad = {p['knee_angle_min_rad']!r} is not below knee_angle_max_rad"
            f" = {p['knee_angle_max_rad']!r}; allowed: min < max")


#: (parameters, rule): a rule applies to a node whose table has all its parameters and returns
#: the problem or None. The safety monitor's two are SafetyLimits' own checks
#: (test_param_file checks that they agree).
CROSS_FIELD_RULES: list[tuple[tuple[str, ...], Callable[[Mapping[str, Any]], str | None]]] = [
    (("rate_hz", "cycle_time_s"), _whole_ticks),
    (("dbm_margin_m", "dbm_warn_m"), _warn_above_stop),
    (("knee_angle_min_rad", "knee_angle_max_rad"), _angle_range),
]


def check_cross_fields(node: str, values: Mapping[str, Value]) -> None:
    """:data:`CROSS_FIELD_RULES` on a node's effective values.

    Raises
    ------
    ConfigError
        Naming where the values came from.
    """
    for names, rule in CROSS_FIELD_RULES:
        if not all(n in values for n in names):
            continue
        problem = rule({n: values[n].value for n in names})
        if problem is not None:
            sources = [values[n].where() for n in names if values[n].source != "default"]
            where = ", ".join(dict.fromkeys(sources)) or "defaults"
            raise ConfigError(f"{where}: {node}: {problem}")


def check_system(params_files: Sequence[str | Path],
                 tables: Mapping[str, Mapping[str, ParamSpec]],
                 overrides: Mapping[str, Mapping[str, Any]] | None = None,
                 override_source: str = "command line") -> dict[str, dict[str, Any]]:
    """Check the params files of a system of nodes (``orthosis bringup``, the launch file)
    and the values given on top of them; returns each node's effective values.

    ``overrides``: node -> {parameter: value} (bringup's options, the launch arguments),
    checked like the files' values and labelled ``override_source``.

    Raises
    ------
    ConfigError
        On the first problem, one line.
    """
    files = [load_params_file(p) for p in params_files]
    for params in files:
        check_params_file(params, tables)
    out = {}
    for node, specs in tables.items():
        ov = {k: Value(v, override_source) for k, v in ((overrides or {}).get(node) or {}).items()}
        for name, value in ov.items():
            if name not in specs:
                raise ConfigError(_unknown(override_source, f"parameter of {node}", name,
                                           specs, value.value))
            check_value(node, name, value, specs[name])
        values = effective_values(node, specs, files, ov)
        check_cross_fields(node, values)
        out[node] = {k: v.value for k, v in values.items()}
    return out


# --- the tables ------------------------------------------------------------------------------

def module_specs(module: str, name: str = "SPECS") -> dict[str, ParamSpec]:
    """The ParamSpec table ``name`` of a node module, without importing the module when it
    can: the module-level ``SPECS = {...}`` assignment is read with ``ast`` and evaluated with
    only ``ParamSpec`` in scope (a node module imports rclpy, numpy and scipy: 1-3 s on a
    loaded machine, where ``orthosis bringup`` must refuse a bad file in under 2 s). A table
    that needs anything else is taken from the imported module instead; either way it is the
    node's own table (test_param_file checks that both ways agree).
    """
    try:
        spec = importlib.util.find_spec(module)
        tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
        scope: dict[str, Any] = {"__builtins__": {}, "ParamSpec": ParamSpec}
        for stmt in tree.body:  # module constants above the table may appear in it
            if not (isinstance(stmt, ast.Assign) and len(stmt.targets) == 1
                    and isinstance(stmt.targets[0], ast.Name)):
                continue
            code = compile(ast.Expression(stmt.value), spec.origin, "eval")
            if stmt.targets[0].id == name:
                table = eval(code, scope)  # noqa: S307 - literals and ParamSpec only
                if isinstance(table, dict) and all(isinstance(v, ParamSpec)
                                                   for v in table.values()):
                    return table
                break
            try:
                scope[stmt.targets[0].id] = eval(code, scope)  # noqa: S307
            except Exception:  # noqa: BLE001 - not a plain constant: not in scope
                pass
    except Exception:  # noqa: BLE001 - anything but a literal table: import the module
        pass
    return dict(getattr(importlib.import_module(module), name))


# --- a node process's own --ros-args ---------------------------------------------------------

@dataclass
class RosArguments:
    """What of a process's ``--ros-args`` concerns its parameters."""

    params_files: list[str] = field(default_factory=list)
    #: ``-p [node:]name:=value`` in order: (node or None, name, Value)
    params: list[tuple[str | None, str, Value]] = field(default_factory=list)
    node_name: str | None = None  # -r __node:=name
    namespace: str | None = None  # -r __ns:=/ns


_VALUE_FLAGS = {"--log-level", "--log-config-file", "-e", "--enclave"}


def parse_ros_arguments(argv: Sequence[str], node_name: str) -> RosArguments:
    """The params files, ``-p`` values and node name/namespace remaps in the ``--ros-args``
    sections of ``argv`` (up to each ``--``), as rcl reads them for node ``node_name``.

    Raises
    ------
    ConfigError
        A ``--params-file`` or ``-p`` with no operand, or a ``-p`` without ``:=``.
    """
    out = RosArguments()
    i, inside = 0, False
    argv = list(argv)
    while i < len(argv):
        arg = argv[i]
        i += 1
        if arg == "--ros-args":
            inside = True
            continue
        if not inside:
            continue
        if arg == "--":
            inside = False
            continue
        if arg in {"--params-file", "-p", "--param", "-r", "--remap"} | _VALUE_FLAGS:
            if i >= len(argv):
                raise ConfigError(f"--ros-args: {arg} needs an operand")
            operand = argv[i]
            i += 1
            if arg == "--params-file":
                out.params_files.append(operand)
            elif arg in ("-p", "--param"):
                lhs, sep, text = operand.partition(":=")
                if not sep:
                    raise ConfigError(f"--ros-args -p {operand}: expected name:=value")
                node, _, name = lhs.rpartition(":")
                try:
                    value = yaml.safe_load(text) if text.strip().startswith("[") else \
                        resolve_scalar(text, False)
                except (ValueError, yaml.YAMLError):
                    raise ConfigError(f"--ros-args -p {operand}: no value") from None
                out.params.append((node or None, name, Value(value, f"-p {operand}")))
            elif arg in ("-r", "--remap"):
                lhs, sep, rhs = operand.partition(":=")
                target, _, what = lhs.rpartition(":")
                if sep and (not target or target == node_name) and what == "__node":
                    out.node_name = rhs
                elif sep and (not target or target == node_name) and what == "__ns":
                    out.namespace = rhs
    return out


def check_node_arguments(node_name: str, specs: Mapping[str, ParamSpec],
                         argv: Sequence[str]) -> dict[str, Any]:
    """Check what a node process is given: every params file of its ``--ros-args`` (syntax,
    and the sections that apply to this node) and its ``-p`` values, then the cross-field
    rules on the values it will run with; returns those values.

    Raises
    ------
    ConfigError
        On the first problem, one line.
    """
    ros = parse_ros_arguments(argv, node_name)
    name = ros.node_name or node_name
    ns = (ros.namespace or "/").rstrip("/")
    fqn = f"{ns}/{name}"
    files = [load_params_file(p) for p in ros.params_files]
    for params in files:
        check_params_file(params, {node_name: specs}, {node_name: fqn}, unknown_nodes=False)
    overrides: dict[str, Value] = {}
    table = dict(BUILTIN_SPECS, **specs)
    for target, pname, value in ros.params:
        if target is not None and not node_key_matches(target, fqn):
            continue
        if pname not in table:
            raise ConfigError(_unknown(value.source, f"parameter of {node_name}", pname,
                                       table, value.value))
        check_value(node_name, pname, value, table[pname])
        _file_value_rules(node_name, pname, value)
        overrides[pname] = value
    values = effective_values(node_name, specs, files, overrides, fqn)
    check_cross_fields(node_name, values)
    return {k: v.value for k, v in values.items()}
