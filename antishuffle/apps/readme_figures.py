"""Every number in README.md has a source: this module renders and checks them.

The registry ``docs/readme-figures.toml`` says where each number of the README comes from:

* **sources**: the JSON a command writes (``antishuffle simulate --json``, ``demo``,
  ``bench --json``, ...), committed under ``docs/measured/`` as the run the README quotes.
  ``config`` (the shipped TOML files) and ``dbc`` (the bus contract) are sources too.
* **figures** and **constants**: a piece of README text with ``{placeholders}``, each
  placeholder a value of a source (or an expression of several), a format and, for
  figures, the tolerance a re-run may drift by.  Constants come from ``config`` or ``dbc``.
* **literals**: README text whose numbers nothing computes (the paper's citation, a
  requirement, a spec value), each with the reason.
* **generated blocks** between ``<!-- BEGIN name -->`` and ``<!-- END name -->`` (the DBC
  table, the telemetry schema, the paper's metric table) are rendered whole.

``render`` rewrites the README from the sources; ``check`` fails when the README differs
from what the sources give (a number edited by hand), when a registered text is no longer
in the README, or when a number in the README's prose and tables is covered by nothing
(fenced code blocks, inline code, HTML comments and link targets are commands, keys and
examples, not claims).  ``compare_fresh`` compares sources re-run now (CI) with the
committed ones, each value within its tolerance: a deterministic figure must reproduce; a
timing figure that drifts is excused only visibly, with both runs' load and machine.

``scripts/readme-figures --help`` is the command line; the README's developer section says
how to register a figure.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import difflib
import importlib
import json
import math
import operator
import os
import re
import shlex
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from antishuffle.apps.metrics import METRIC_NAMES
from antishuffle.apps.readme_layout import code_layout
from antishuffle.apps.readme_tuning import renderers as tuning_renderers
from antishuffle.apps.report import _COLUMNS
from antishuffle.bus import load_database, markdown_table
from antishuffle.command import run_cli
from antishuffle.resources import config_file
from antishuffle.telemetry.schema import render_markdown

REPO = Path(__file__).resolve().parents[2]
README = REPO / "README.md"
REGISTRY = REPO / "docs" / "readme-figures.toml"

NUMBER = r"[-−+]?\d+(?:,\d{3})*(?:\.\d+)?(?:[eE][-+]?\d+)?"
_NUMBER_RE = re.compile(rf"(?<![\w.]){NUMBER}")
_PLACEHOLDER = re.compile(r"\{(\w+)\}")
_REF = re.compile(r"\$\(([^)]+)\)")
BUILT_IN = {"config", "dbc", "code"}   # sources every registry has: shipped config, DBC, code constants
LOAD_EXCUSE = 1.0      # a timing figure may drift when the re-run's 1-min load was this much higher


class FigureError(ValueError):
    """The registry or a source is wrong (a key that is not there, a bad tolerance, ...)."""


# -- sources ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Source:
    """A JSON a command writes. ``file``: the committed copy the README quotes; ``command``:
    how it was made (one or more command lines; ``{out}``: a fresh directory, ``{json}``:
    ``{out}/<output>``; a leading ``NAME=value`` sets an environment variable);
    ``files``: several JSON files under ``{out}`` (or CI's ``fresh`` directory) kept as one
    document ``{file name without .json: content}``; ``deterministic``: the check re-runs it and each value
    must reproduce; else ``fresh`` names its file (or directory, with ``files``) under CI's
    artifact directory, ``load`` and ``machine`` the JSON paths of the run's 1-min load
    average and CPU model."""

    name: str
    file: Path
    commands: tuple[str, ...]
    output: str
    deterministic: bool
    files: tuple[str, ...] = ()
    fresh: str | None = None
    load: str | None = None
    machine: str | None = None

    def run(self, out_dir: Path) -> Path:
        """Run the commands; returns the JSON they wrote (``files``: merged into one)."""

        out_dir.mkdir(parents=True, exist_ok=True)
        target = out_dir / self.output
        for command in self.commands:
            words = [w.replace("{out}", str(out_dir)).replace("{json}", str(target)) for w in shlex.split(command)]
            env = dict(os.environ)
            while words and re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", words[0]):
                key, _, value = words.pop(0).partition("=")
                env[key] = value
            if words[0] == "antishuffle":
                words = [sys.executable, "-m", "antishuffle.apps.cli", *words[1:]]
            words = [sys.executable if w == "python" else w for w in words]
            proc = subprocess.run(words, cwd=REPO, capture_output=True, text=True, env=env)
            if proc.returncode != 0:
                raise FigureError(f"source {self.name}: `{command}` exited {proc.returncode}:\n"
                                  f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
        if self.files:
            self.merge(out_dir, target)
        if not target.exists():
            raise FigureError(f"source {self.name}: the commands wrote no {self.output}")
        return target

    def merge(self, directory: Path, target: Path) -> Path:
        """``files`` under ``directory`` as one JSON document at ``target``."""
        document = {}
        for name in self.files:
            path = directory / name
            if not path.exists():
                raise FigureError(f"source {self.name}: {path} was not written")
            document[name.removesuffix(".json")] = json.loads(path.read_text())
        target.write_text(json.dumps(document, indent=2) + "\n")
        return target


def without_machine_paths(text: str) -> str:
    """A committed source names no path of this machine: the interpreter's environment and
    the checkout become relative ones (a clone has neither where this one has them)."""
    env = str(Path(sys.executable).parent.parent)
    return text.replace(env, ".venv").replace(str(REPO), ".")


def _config_value(path: str) -> Any:
    """``ecu.toml:envelope.max_abs_nm``: a value of a shipped config file."""

    file, _, key = path.partition(":")
    data = tomllib.loads(config_file(*file.split("/")).read_text())
    return lookup(data, key, f"config:{file}")


def _dbc_value(path: str) -> Any:
    """``ASC_TorqueComp.cycle_time`` or ``ASC_TorqueComp.TorqueComp.scale``: the DBC's."""

    parts = path.split(".")
    try:
        message = load_database().get_message_by_name(parts[0])
    except KeyError:
        raise FigureError(f"dbc: no message {parts[0]}") from None
    if len(parts) == 2:
        return getattr(message, parts[1])
    if len(parts) == 3:
        return getattr(message.get_signal_by_name(parts[1]), parts[2])
    raise FigureError(f"dbc:{path}: expected MESSAGE.attribute or MESSAGE.SIGNAL.attribute")


def _code_value(path: str) -> Any:
    """``antishuffle.apps.metrics.WINDOW_S``: a constant of a module; below it attributes,
    the defaults of dataclass or pydantic fields (``ecu.service_config.TaskSection.recovery_s``),
    and then a ``lookup`` path into a value (``..._STATIC.[0=controller/horizon_steps].5``)."""

    parts = re.split(r"\.(?![^\[]*\])", path)
    for split in range(len(parts) - 1, 0, -1):
        try:
            node = importlib.import_module(".".join(parts[:split]))
        except ImportError:
            continue
        rest = parts[split:]
        while rest:
            name = rest[0]
            fields = getattr(node, "model_fields", None)
            defaults = ({f.name: f.default for f in dataclasses.fields(node)}
                        if isinstance(node, type) and dataclasses.is_dataclass(node) else {})
            if fields is not None and name in fields:       # a pydantic model's default
                node = fields[name].default
            elif name in defaults:                          # a dataclass field's default
                node = defaults[name]
            elif name.isidentifier() and hasattr(node, name):
                node = getattr(node, name)
            else:
                return lookup(node, ".".join(rest), f"code:{path}")
            rest = rest[1:]
        return node
    raise FigureError(f"code:{path}: no such module")


def lookup(data: Any, path: str, where: str) -> Any:
    """A value by a dotted path: ``a.b.0`` (list index) or ``[key=value]`` (the list item
    whose ``key`` is ``value``)."""
    node = data
    for part in [p for p in re.split(r"\.(?![^\[]*\])", path) if p]:
        match = re.fullmatch(r"\[(\w+)=([^\]]+)\]", part)
        if match and isinstance(node, (list, tuple)):
            key = int(match[1]) if match[1].isdigit() else match[1]
            found = [item for item in node if (isinstance(item, dict) and str(item.get(key)) == match[2])
                     or (isinstance(item, (list, tuple)) and isinstance(key, int) and len(item) > key
                         and str(item[key]) == match[2])]
            if not found:
                raise FigureError(f"{where}: no item with {match[1]} = {match[2]} (path {path})")
            node = found[0]
        elif isinstance(node, (list, tuple)) and part.lstrip("-").isdigit():
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            keys = sorted(node) if isinstance(node, dict) else type(node).__name__
            raise FigureError(f"{where}: no '{part}' in path {path} (there: {keys})")
    return node


# -- values and expressions ---------------------------------------------------------------

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
        ast.Pow: operator.pow, ast.USub: operator.neg, ast.UAdd: operator.pos}
_FUNCS = {"min": min, "max": max, "abs": abs, "round": round}


def _evaluate(node: ast.AST, names: Mapping[str, Any]) -> Any:
    if isinstance(node, ast.Expression):
        return _evaluate(node.body, names)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return node.value
    if isinstance(node, ast.Name) and node.id in names:
        return names[node.id]
    if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
        a, b = _evaluate(node.left, names), _evaluate(node.right, names)
        return None if a is None or b is None else _OPS[type(node.op)](a, b)
    if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
        a = _evaluate(node.operand, names)
        return None if a is None else _OPS[type(node.op)](a)
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS:
        args = [_evaluate(a, names) for a in node.args]
        return None if any(a is None for a in args) else _FUNCS[node.func.id](*args)
    raise FigureError(f"not allowed in a figure expression: {ast.dump(node)}")


@dataclasses.dataclass(frozen=True)
class Tolerance:
    """How far a re-run may move a value: ``digits`` (it renders the same, or one unit of
    its last printed digit off), ``abs X``, ``rel X`` or ``xF`` (within a factor F)."""

    kind: str
    amount: float = 0.0

    @staticmethod
    def parse(text: str) -> Tolerance:
        text = text.strip()
        if text == "digits":
            return Tolerance("digits")
        if match := re.fullmatch(r"(abs|rel)\s+([0-9.eE+-]+)", text):
            return Tolerance(match[1], float(match[2]))
        if match := re.fullmatch(r"x\s*([0-9.]+)", text):
            if float(match[1]) < 1.0:
                raise FigureError(f"tolerance '{text}': a factor is at least 1")
            return Tolerance("factor", float(match[1]))
        raise FigureError(f"tolerance '{text}': expected digits, 'abs X', 'rel X' or 'xF'")

    def holds(self, committed: float, fresh: float, unit: float) -> bool:
        if self.kind == "digits":
            return abs(fresh - committed) <= unit * (1.0 + 1e-9)
        if self.kind == "abs":
            return abs(fresh - committed) <= self.amount
        if self.kind == "rel":
            return abs(fresh - committed) <= self.amount * abs(committed)
        if committed == 0.0 or fresh == 0.0 or committed * fresh < 0.0:
            return committed == fresh
        return 1.0 / self.amount <= fresh / committed <= self.amount

    def __str__(self) -> str:
        return {"digits": "same digits", "abs": f"+-{self.amount:g}", "rel": f"+-{self.amount:.0%}",
                "factor": f"within x{self.amount:g}"}[self.kind]


@dataclasses.dataclass(frozen=True)
class Value:
    """One placeholder: ``expr`` is a reference ``source:path`` or an expression with
    ``$(source:path)`` references; ``fmt`` a Python format spec (``s`` for text);
    ``none`` the text for a missing value; ``minus`` the minus sign to print."""

    name: str
    expr: str
    fmt: str = "g"
    none: str = "–"
    minus: str = "-"
    tol: Tolerance = Tolerance("digits")
    timing: bool = False

    def refs(self) -> list[str]:
        found = _REF.findall(self.expr)
        return found if found else [self.expr]

    def sources(self) -> set[str]:
        return {ref.split(":", 1)[0] for ref in self.refs()}

    def evaluate(self, resolve: Callable[[str], Any]) -> Any:
        refs = _REF.findall(self.expr)
        if not refs:
            return resolve(self.expr)
        names = {f"_v{i}": resolve(ref) for i, ref in enumerate(refs)}
        counter = iter(range(len(refs)))
        code = _REF.sub(lambda m: f"_v{next(counter)}", self.expr)
        return _evaluate(ast.parse(code, mode="eval"), names)

    def render(self, value: Any) -> str:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return self.none
        if self.fmt == "s":
            return str(value)
        if self.fmt.endswith("d") and isinstance(value, float) and value.is_integer():
            value = int(value)
        text = format(value, self.fmt)
        return text.replace("-", self.minus) if self.minus != "-" else text

    def last_digit(self, value: float) -> float:
        """One unit of the last digit ``value`` is printed with (the ``digits`` tolerance)."""
        text = self.render(value).lstrip("+-−").replace(",", "")
        mantissa, _, exponent = text.rstrip("%").lower().partition("e")
        places = len(mantissa.partition(".")[2])
        unit = 10.0 ** (int(exponent or 0) - places)
        return unit / 100.0 if text.endswith("%") else unit


# -- registry entries ---------------------------------------------------------------------

@dataclasses.dataclass
class Entry:
    """A registered README text: ``kind`` figure, constant or literal."""

    kind: str
    text: str
    values: dict[str, Value]
    why: str = ""
    _pattern: re.Pattern | None = dataclasses.field(default=None, repr=False)

    @property
    def pattern(self) -> re.Pattern:
        """The text as a regex: placeholders match a number (or their ``none`` text),
        any run of whitespace matches any run of whitespace (the README wraps lines)."""
        if self._pattern is None:
            parts, pos = [], 0
            for match in _PLACEHOLDER.finditer(self.text):
                parts.append(_literal(self.text[pos:match.start()]))
                value = self.values[match[1]]
                alternatives = [NUMBER + r"%?", re.escape(value.none)]
                if value.fmt == "s":
                    alternatives = [r".+?"]
                parts.append(f"(?P<{match[1]}>{'|'.join(alternatives)})")
                pos = match.end()
            parts.append(_literal(self.text[pos:]))
            self._pattern = re.compile("".join(parts), re.S)
        return self._pattern

    def label(self) -> str:
        return " ".join(self.text.split())[:70]


def _literal(text: str) -> str:
    return r"\s+".join(re.escape(word) for word in re.split(r"\s+", text.replace("{{", "{").replace("}}", "}")))


def _value(name: str, spec: Any, kind: str) -> Value:
    if isinstance(spec, str):
        spec = {"value": spec}
    if not isinstance(spec, dict) or "value" not in spec:
        raise FigureError(f"placeholder {{{name}}}: give a reference 'source:path' or a table with 'value'")
    unknown = set(spec) - {"value", "format", "none", "minus", "tol"}
    if unknown:
        raise FigureError(f"placeholder {{{name}}}: unknown keys {sorted(unknown)}")
    tol = Tolerance.parse(spec.get("tol", "digits"))
    value = Value(name=name, expr=spec["value"], fmt=spec.get("format", "g"), none=spec.get("none", "–"),
                  minus=spec.get("minus", "-"), tol=tol, timing=tol.kind not in ("digits",))
    if kind == "constant" and not value.sources() <= BUILT_IN:
        raise FigureError(f"constant placeholder {{{name}}}: constants come from config:, dbc: or code:, "
                          f"got {value.expr}")
    return value


@dataclasses.dataclass
class Registry:
    sources: dict[str, Source]
    entries: list[Entry]
    blocks: dict[str, tuple[str, Tolerance, tuple[str, ...]]]   # block -> (source, tolerance, paths compared)

    @staticmethod
    def load(path: Path = REGISTRY) -> Registry:
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise FigureError(f"{path}: {exc}") from None
        sources = {}
        for name, spec in data.get("source", {}).items():
            try:
                commands = spec["command"]
                sources[name] = Source(name=name, file=REPO / spec["file"],
                                       commands=(commands,) if isinstance(commands, str) else tuple(commands),
                                       output=spec.get("output", Path(spec["file"]).name),
                                       deterministic=bool(spec.get("deterministic", False)),
                                       files=tuple(spec.get("files", ())),
                                       fresh=spec.get("fresh"), load=spec.get("load"), machine=spec.get("machine"))
            except KeyError as exc:
                raise FigureError(f"{path}: source.{name}: missing key {exc}") from None
        entries = []
        for kind in ("figure", "constant", "literal"):
            for i, spec in enumerate(data.get(kind, [])):
                where = f"{path.name}: {kind}[{i}]"
                text = spec.get("text")
                if not isinstance(text, str) or not text.strip():
                    raise FigureError(f"{where}: needs a 'text'")
                names = _PLACEHOLDER.findall(text)
                if kind == "literal":
                    if names or not spec.get("why"):
                        raise FigureError(f"{where}: a literal has no placeholders and says 'why' ({text!r})")
                    entries.append(Entry(kind, text, {}, spec["why"]))
                    continue
                values = {}
                for name in names:
                    if name not in spec:
                        raise FigureError(f"{where}: placeholder {{{name}}} has no value ({text!r})")
                    try:
                        values[name] = _value(name, spec[name], kind)
                    except FigureError as exc:
                        raise FigureError(f"{where}: {exc}") from None
                bare = _PLACEHOLDER.sub(" ", text.replace("{{", "").replace("}}", ""))
                exempt = _exempt_spans(bare)
                if any(not _inside(m.start(), exempt) for m in _NUMBER_RE.finditer(bare)):
                    raise FigureError(f"{where}: a number outside a placeholder has no source ({text!r})")
                for value in values.values():
                    missing = value.sources() - set(sources) - BUILT_IN
                    if missing:
                        raise FigureError(f"{where}: unknown source {sorted(missing)} in {value.expr}")
                entries.append(Entry(kind, text, values, spec.get("why", "")))
        blocks = {}
        for name, spec in data.get("block", {}).items():
            spec = {"source": spec} if isinstance(spec, str) else spec
            if spec.get("source") not in sources:
                raise FigureError(f"{path.name}: block.{name}: unknown source {spec.get('source')!r}")
            blocks[name] = (spec["source"], Tolerance.parse(spec.get("tol", "digits")), tuple(spec.get("compare", ())))
        return Registry(sources, entries, blocks)


# -- resolving values ---------------------------------------------------------------------

class Resolver:
    """Values by reference, from the committed sources (or from ``override`` files)."""

    def __init__(self, registry: Registry, override: Mapping[str, Path] | None = None) -> None:
        self.registry = registry
        self.override = dict(override or {})
        self._cache: dict[str, Any] = {}

    def document(self, source: str) -> Any:
        if source not in self._cache:
            spec = self.registry.sources[source]
            path = self.override.get(source, spec.file)
            try:
                self._cache[source] = json.loads(path.read_text())
            except FileNotFoundError:
                raise FigureError(f"source {source}: {path} does not exist; make it with "
                                  f"`scripts/readme-figures --refresh {source}`") from None
        return self._cache[source]

    def __call__(self, ref: str) -> Any:
        source, sep, path = ref.partition(":")
        if not sep:
            raise FigureError(f"reference '{ref}': expected source:path")
        if source == "config":
            return _config_value(path)
        if source == "dbc":
            return _dbc_value(path)
        if source == "code":
            return _code_value(path)
        return lookup(self.document(source), path, f"source {source}")


# -- generated blocks ---------------------------------------------------------------------

def _paper_table(results: list[dict]) -> str:

    lines = ["| controller | road | " + " | ".join(METRIC_NAMES) + " |",
             "|" + "---|" * (len(METRIC_NAMES) + 2)]
    for result in results:
        for road, metrics in result["segments"].items():
            cells = []
            for name in METRIC_NAMES:
                value = metrics.get(name)
                cells.append("–" if value is None else _COLUMNS[name][1].format(value))
            lines.append(f"| {result['controller']} | {road} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _gain_table(gain: dict) -> str:
    names = list(gain["regimes"])
    horizons = [n for n in gain["regimes"][names[0]] if n != "inf"]
    lines = ["| N | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for n in horizons:
        cells = [f"{gain['regimes'][name][n]['relative_gain_error']:.1e}" for name in names]
        mark = f"**{n}**" if int(n) == gain["horizon_steps"] else n
        lines.append(f"| {mark} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _soak_row(soak: dict, us: Callable[[float], str], verdict: Callable[..., str]) -> tuple[str, str, str, str]:
    """The outlier target's row: the bench's soak section, with when and how it ran (CI's
    ``bench --quick`` does not run it, so the README quotes the committed run)."""
    names = ("cycles beyond 2 ms, 10-minute soak, SCHED_FIFO", "control steps beyond 2 ms, 10-minute soak, SCHED_FIFO")
    if soak.get("skipped") or soak.get("cycles") is None:
        return ("cycles and control steps beyond 2 ms, 10-minute soak under SCHED_FIFO (`bench` soak section)",
                f"not run: {soak.get('skipped', 'no soak section')}", "none", verdict(*names))
    stalls = soak.get("machine_stalls") or {}
    slow = soak.get("slowest_over_limit") or []
    # the stage each slow cycle spent longest in ("receive" is waiting for the frame, not work)
    work = [{k: v for k, v in w.get("stages_us", {}).items() if k != "receive"} for w in slow]
    where = sorted({max(stages, key=stages.get) for stages in work if stages})
    met = verdict(*names)
    return (f"cycles and control steps beyond {soak['limit_ms']:g} ms, {soak['duration_s'] / 60:.0f}-minute soak under "
            f"SCHED_FIFO (`bench` soak section, {soak['measured_at']}: `{soak['command']}`; CI's `--quick` does not "
            "run it)",
            f"{soak['cycles_over_limit']} of {soak['cycles']} cycles (max {us(soak['cycle_max_us'])}"
            + (f", in the {' / '.join(where)} stage" if where else "")
            + f", {soak['own_work_over_limit']} with as much CPU time as wall time), {soak['steps_over_limit']} "
            f"control steps (max {us(soak['step_max_us'])}); the machine stalled {stalls.get('count', 0)} times, up "
            f"to {stalls.get('max_ms', 0.0):.0f} ms; {soak['answers_late']} answers late", "none",
            "**not met**" if met == "**partly met**" else met)   # one target: no outlier of either kind


def _performance_table(bench: dict) -> str:
    """The Performance table from ``antishuffle bench --json``: each figure with its target
    and whether this run met it (a timing never fails the bench; the verdict is the run's)."""
    def us(x: float) -> str:
        return f"{x:.0f} µs" if x < 1000 else f"{x / 1e3:.2f} ms"

    def ms(x: float) -> str:
        return f"{x:.2f} ms"

    target = {row["figure"]: row for row in bench["targets"]}

    def verdict(*names: str) -> str:
        rows = [target[n] for n in names if n in target]
        if any(r["met"] is None for r in rows) or not rows:
            return "not measured"
        if all(r["met"] for r in rows):
            return "met"
        return "**not met**" if not any(r["met"] for r in rows) else "**partly met**"

    def targets(*names: str) -> str:
        found = [n for n in names if n in target]
        if len(found) == 1:
            return target[found[0]]["target"].replace(" us", " µs")
        return "; ".join(f"{n.split(',', 1)[-1].strip()} {target[n]['target']}".replace(" us", " µs") for n in found)

    step = bench["control_step_us"]
    control = bench["control"]
    fifo = control["control_step_us_fifo"]
    horizons = sorted(step, key=int)
    others = [n for n in horizons if n != "50"]
    ref = control["reference_step_us"]
    gain = control["gain_us"]
    bus = bench["bus"]["configs"]
    derived = bench["bus"]["derived"]
    sim = bench["sim"]
    start = bench["startup"]
    floor = bench["floor"]
    memory = bench["memory"]
    # the bus configurations of the targets, as their labels name them (antishuffle/apps/bench/suite.py)
    configs = {"idle, normal": "no-load-normal", "idle, normal, ECU and plant on separate CPUs": "no-load-normal-pinned",
               "idle, SCHED_FIFO": "no-load-fifo", "loaded, SCHED_FIFO": "load-fifo"}
    fifo_labels = ("idle, SCHED_FIFO", "loaded, SCHED_FIFO")
    cycle_labels = ("idle, normal", *fifo_labels)

    def each(labels, value) -> str:
        return "; ".join(f"{label} {value(bus[configs[label]])}" for label in labels)

    rows = [
        ("control step, N = 50 (alqt: operating point, Jacobian, ZOH, Riccati, Kalman, RLS, switch)",
         f"median {us(step['50']['p50'])}, p99 {us(step['50']['p99'])}, max {us(step['50']['max'])} "
         f"({step['50']['n']} steps); under SCHED_FIFO (in bursts: the kernel's real-time bandwidth limit) max "
         f"{us(fifo['50']['max'])}",
         targets("control step N=50, median", "control step N=50, p99"),
         verdict("control step N=50, median", "control step N=50, p99")),
        (f"control step, N = {' / '.join(others)}",
         f"median {' / '.join(us(step[n]['p50']) for n in others)}, "
         f"p99 {' / '.join(us(step[n]['p99']) for n in others)}", "", ""),
        (f"same step, readable numpy backend, N = {' / '.join(horizons)}",
         f"median {' / '.join(us(ref[n]['p50']) for n in horizons)} "
         f"({' / '.join(format(control['speedup_vs_reference'][n], '.0f') + '×' for n in horizons)} slower)", "", ""),
        ("step with `scipy.linalg.solve_discrete_are` + gain instead of the N-step recursion",
         f"median {us(bench['dare_step_us']['scipy']['p50'])} "
         f"({bench['dare_step_us']['ratio_p50_vs_control_step']['scipy']['50']:.0f}× the compiled step at N = 50)",
         "", ""),
        ("step with python-control `dlqr` instead",
         f"median {us(bench['dare_step_us']['dlqr']['p50'])} "
         f"({bench['dare_step_us']['ratio_p50_vs_control_step']['dlqr']['50']:.0f}×)", "", ""),
        ("gain alone: compiled N-step recursion (N = 25) / DARE + gain / dlqr",
         f"{us(gain['riccati_fast']['25']['p50'])} / {us(gain['scipy_dare']['p50'])} / {us(gain['dlqr']['p50'])}",
         "", ""),
        (f"ECU service cycle, trigger in hand → its bookkeeping done (docs/performance.md), median / p99; "
         f"against the control step at the shipped N = {derived['control_step_horizon']} "
         f"({us(derived['control_step_p50_us'])})",
         each(cycle_labels, lambda c: f"{us(c['service_cycle_us']['p50'])} / {us(c['service_cycle_us']['p99'])}")
         + " (" + " / ".join(f"{derived['cycle_over_step'][configs[label]]:.0f}×" for label in cycle_labels)
         + " the step)",
         "median ≤ 3× the step, p99 ≤ 200 µs",
         verdict(*(f"service cycle / control step, median, {label}" for label in cycle_labels),
                 *(f"service cycle p99, {label}" for label in cycle_labels))),
        (f"RX→TX p99, ECU process, udp_multicast cross-process ({bench['bus']['scenario']} run, "
         f"{bus['no-load-normal']['cycles']} cycles)",
         each(("idle, normal", "idle, normal, ECU and plant on separate CPUs", *fifo_labels),
              lambda c: ms(c["rx_tx_ms"]["p99"])),
         "≤ 0.5 ms idle, normal; ≤ 0.3 ms SCHED_FIFO",
         verdict(*(f"RX->TX p99, {label}" for label in configs))),
        ("ECU period jitter \\|T − 20 ms\\|, p99",
         each(("idle, normal", *fifo_labels), lambda c: ms(c["jitter_ms"]["p99"]))
         + f" (with the load, no SCHED_FIFO: {ms(bus['load-normal']['jitter_ms']['p99'])})",
         "≤ 0.2 ms SCHED_FIFO", verdict(*(f"period jitter p99, {label}" for label in fifo_labels))),
        _soak_row(bench.get("soak") or {}, us, verdict),
        ("plant alone (eq. 1 + rigid twin, RK4)",
         f"{sim['plant_x_realtime']:.0f}× real time in 20 ms calls, {sim['plant_x_realtime_single_call']:.0f}× in "
         f"one call (readable float code {sim['plant_reference_x_realtime']:.1f}×)",
         targets("plant alone"), verdict("plant alone")),
        ("one closed-loop `paper` run, with its trace",
         f"{sim['closed_loop_x_realtime']:.0f}× real time (readable backends {sim['closed_loop_reference_x_realtime']:.1f}×)",
         targets("closed loop, one paper run"), verdict("closed loop, one paper run")),
        (f"batch: {sim['batch']['seeds']} seeds × {len(sim['batch']['controllers'])} controllers on "
         f"{sim['batch']['workers']} worker processes (`python -m antishuffle.apps.batch`)",
         f"{sim['batch_sim_s_per_s']:.0f} simulated s per wall s ({sim['batch']['sim_s_per_s_with_start_up']:.0f} "
         f"counting the {sim['batch']['start_up_s']:.1f} s worker start-up)",
         targets("batch (2 cores)"), verdict("batch (2 cores)")),
        ("ECU start → ready, after the install-time `antishuffle warmup`: first start / the next",
         f"{start['cold_s']:.2f} s / {start['warm_s']:.2f} s (the warm-up {start['warmup_s']:.0f} s; without it "
         f"{start['no_warmup_s']:.2f} s on the reference backend, nothing compiled)",
         targets("ECU start to ready, first start after the warm-up"),
         verdict("ECU start to ready, first start after the warm-up")),
        ("machine floor, SCHED_FIFO: a thread woken at a deadline / woken early and polling; the control step "
         "once per 20 ms (cold caches) against back to back",
         f"late p99 {us(floor['sleep_late_us']['p99'])} / {us(floor['poll_late_us']['p99'])}; "
         f"{us(floor['cold_step_us']['p50'])} against {us(floor['warm_step_us']['p50'])} "
         f"({floor['cold_warm_ratio']:.0f}×)", "", ""),
    ]
    cli = bench.get("cli")
    if cli:
        rows.append(("`antishuffle --help` start-up (`bench` cli section, against `python -c pass` in the same run)",
                     f"{cli['help_ratio']:.1f}× ({cli['help_ms']:.0f} ms; `simulate --help`, which loads the "
                     f"numerics: {cli['simulate_help_ratio']:.0f}×)",
                     targets("antishuffle --help start / python -c pass"),
                     verdict("antishuffle --help start / python -c pass")))
    rows.append(("peak RSS", f"ECU process {memory['ecu_peak_rss_mib']:.0f} MiB; batch worker "
                             f"{memory['batch_worker_peak_rss_mib']:.0f} MiB", "", ""))
    if bench.get("quick"):
        rows.append(("(a `--quick` run: fewer samples)", "", "", ""))
    lines = ["| figure | measured | target | |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c.replace('<=', '≤').replace('>=', '≥')} | {d} |" for a, b, c, d in rows]
    return "\n".join(lines)


def block_renderers() -> dict[str, Callable[[Resolver], str]]:
    """Generated blocks by name: ``<!-- BEGIN name -->`` ... ``<!-- END name -->``."""
    def dbc_table(_: Resolver) -> str:
        return markdown_table(load_database()).strip()

    def telemetry_schema(_: Resolver) -> str:
        return render_markdown().strip()

    def layout(_: Resolver) -> str:
        return code_layout()

    return {"code-layout": layout, "dbc-table": dbc_table, "telemetry-schema": telemetry_schema,
            "paper-table": lambda r: _paper_table(r.document("simulate")),
            "gain-table": lambda r: _gain_table(r.document("gain")),
            "performance-table": lambda r: _performance_table(r.document("bench")),
            **tuning_renderers()}


# the bench's bus configurations as the tables name them (antishuffle/apps/bench/suite.py's labels)
BUS_CONFIG_LABELS = {"no-load-normal": "idle, normal", "no-load-normal-pinned": "idle, normal, pinned",
                     "no-load-fifo": "idle, SCHED_FIFO", "load-fifo": "busy loop per core, SCHED_FIFO"}


def _stage_table(bench: dict) -> str:
    """docs/performance.md: the ECU's cycle stage by stage in each bus configuration of the
    committed bench run, median / p99 µs."""
    bus = bench["bus"]["configs"]
    configs = [c for c in BUS_CONFIG_LABELS if c in bus]
    stages: list[str] = []
    for c in configs:
        stages += [s for s in bus[c]["stages_us"] if s not in stages]

    def cell(h: dict | None, digits: int | None = None) -> str:
        if not h or h.get("p50") is None:
            return "–"
        return " / ".join(f"{v:.{digits if digits is not None else (0 if v >= 10 else 1)}f}" for v in (h["p50"], h["p99"]))
    lines = ["| stage, median / p99 µs | " + " | ".join(BUS_CONFIG_LABELS[c] for c in configs) + " |",
             "|---|" + "---|" * len(configs)]
    for stage in stages:
        label = "receive (waiting for the frame, not work)" if stage == "receive" else stage
        lines.append(f"| {label} | " + " | ".join(cell(bus[c]["stages_us"].get(stage)) for c in configs) + " |")
    lines.append("| **service cycle** (decode … stats) | "
                 + " | ".join(cell(bus[c]["service_cycle_us"]) for c in configs) + " |")
    lines.append("| RX→TX, ms | " + " | ".join(cell(bus[c]["rx_tx_ms"], digits=2) for c in configs) + " |")
    lines.append("| period jitter, ms | " + " | ".join(cell(bus[c]["jitter_ms"], digits=2) for c in configs) + " |")
    lines.append("| load average after | " + " | ".join(f"{bus[c]['load_average_after'][0]:.1f}" for c in configs)
                 + " |")
    return "\n".join(lines)


def _target_table(bench: dict) -> str:
    """docs/performance.md: every target of the committed bench run with its measurement."""
    lines = [f"`antishuffle bench`, {bench.get('measured_at', 'date not recorded')}, load average "
             f"{bench['machine']['load_average_1_5_15'][0]:.1f} at the start, {bench['load_average_end'][0]:.1f} at "
             "the end (docs/measured/bench.json):", "", "| figure | target | measured | |", "|---|---|---|---|"]
    for row in bench["targets"]:
        value = row["measured"]
        shown = "–" if value is None else (f"{value:.3g}" if abs(value) < 100 else f"{value:.0f}")
        unit = row["target"].split(" ", 2)[2] if row["target"].count(" ") >= 2 else ""
        verdict = {True: "met", False: "**not met**", None: "not measured"}[row["met"]]
        target = row["target"].replace("<=", "≤").replace(">=", "≥").replace(" us", " µs")
        lines.append(f"| {row['figure']} | {target} | {shown} {unit.replace('us', 'µs')} | {verdict} |")
    return "\n".join(lines)


def document_block_renderers() -> dict[str, dict[str, Callable[[Resolver], str]]]:
    """Generated blocks of documents other than the README, by the document's path."""
    return {"docs/performance.md": {"performance-targets": lambda r: _target_table(r.document("bench")),
                                    "performance-stages": lambda r: _stage_table(r.document("bench"))}}


_BLOCK = re.compile(r"(<!-- BEGIN ([\w-]+) -->\n)(.*?)([ \t]*<!-- END \2 -->)", re.S)


# -- the README ---------------------------------------------------------------------------

@dataclasses.dataclass
class Problem:
    line: int
    text: str

    def __str__(self) -> str:
        return f"README.md:{self.line}: {self.text}" if self.line else self.text


def _line_of(text: str, pos: int) -> int:
    return text.count("\n", 0, pos) + 1


def _exempt_spans(text: str) -> list[tuple[int, int]]:
    """Where numbers are not claims: generated blocks, fenced code, inline code, HTML
    comments, link targets and URLs, hex ids, references to equations, figures, tables,
    the numbers of an ordered list, IPv4 addresses."""
    patterns = [_BLOCK.pattern, r"^```.*?^```", r"`[^`\n]+(?:\n[^`\n]+)?`", r"<!--.*?-->", r"\]\([^)]*\)", r"https?://\S+",
                r"\b0x[0-9A-Fa-f]+\b", r"\b(?:eqs?|Eqs?)\.\s*\d+(?:\s*[–,-]\s*\d+)*",
                r"\bFigs?\.\s*\d+[a-z]?(?:\s*(?:[–,-]|and)\s*\d+[a-z]?)*", r"\bTable\s+[IVX]+\b",
                r"^[ \t]*\d+\.(?=\s)", r"\b\d{1,3}(?:\.\d{1,3}){3}\b"]
    spans = []
    for pattern in patterns:
        spans += [m.span() for m in re.finditer(pattern, text, re.S | re.M)]
    return spans


def _inside(pos: int, spans: Iterable[tuple[int, int]]) -> bool:
    return any(a <= pos < b for a, b in spans)


def _render_blocks(text: str, renderers: Mapping[str, Callable[[Resolver], str]], resolve: Resolver,
                   problems: list[Problem], document: str) -> str:
    """``text`` with each generated block of ``renderers`` made again from the sources."""
    for match in list(_BLOCK.finditer(text)):
        if match[2] not in renderers:
            problems.append(Problem(_line_of(text, match.start()), f"generated block '{match[2]}' has no renderer"))
    for name, renderer in renderers.items():
        pattern = re.compile(rf"^([ \t]*)(<!-- BEGIN {name} -->\n)(.*?)([ \t]*<!-- END {name} -->)", re.S | re.M)
        if not pattern.search(text):
            problems.append(Problem(0, f"{document} has no generated block '{name}'"))
            continue
        try:
            body = renderer(resolve)
        except FigureError as exc:
            problems.append(Problem(0, f"block {name}: {exc}"))
            continue
        text = pattern.sub(lambda m: m.group(1) + m.group(2) + "".join(
            f"{m.group(1)}{line}\n" if line else "\n" for line in body.split("\n")) + m.group(4), text)
    return text


def render_document(path: Path, resolve: Resolver) -> tuple[str, list[Problem]]:
    """Another document with generated blocks (``DOCUMENT_BLOCKS``): only its blocks are
    made from the sources; its prose is not a README claim."""
    problems: list[Problem] = []
    name = path.relative_to(REPO).as_posix() if path.is_relative_to(REPO) else path.name
    text = _render_blocks(path.read_text(), document_block_renderers()[name], resolve, problems, name)
    return text, problems


def render(text: str, registry: Registry, resolve: Resolver) -> tuple[str, list[Problem]]:
    """The README with every generated block and registered value as the sources give
    them; and the problems: texts not found, blocks missing, values that cannot be made."""
    problems: list[Problem] = []
    text = _render_blocks(text, block_renderers(), resolve, problems, "README.md")
    for entry in registry.entries:
        if entry.kind == "literal":
            continue
        try:
            rendered = {name: value.render(value.evaluate(resolve)) for name, value in entry.values.items()}
        except (FigureError, TypeError, ZeroDivisionError) as exc:
            problems.append(Problem(0, f"{entry.kind} '{entry.label()}': {exc}"))
            continue
        matches = list(entry.pattern.finditer(text))
        if not matches:
            problems.append(Problem(0, f"{entry.kind} not found in README.md: '{entry.label()}' "
                                       f"(the text changed? update docs/readme-figures.toml)"))
            continue
        for match in reversed(matches):
            for name in sorted(entry.values, key=lambda n: -match.start(n)):
                text = text[:match.start(name)] + rendered[name] + text[match.end(name):]
    return text, problems


def unsourced(text: str, registry: Registry) -> list[Problem]:
    """Numbers of the README's prose and tables that no generated block, figure, constant
    or literal covers."""
    covered = _exempt_spans(text)
    for entry in registry.entries:
        pattern = entry.pattern if entry.kind != "literal" else re.compile(_literal(entry.text), re.S)
        covered += [m.span() for m in pattern.finditer(text)]
    problems = []
    for match in _NUMBER_RE.finditer(text):
        if not _inside(match.start(), covered):
            line = text[text.rfind("\n", 0, match.start()) + 1: text.find("\n", match.end())]
            problems.append(Problem(_line_of(text, match.start()),
                                    f"'{match[0]}' has no source (in: {line.strip()[:100]})"))
    return problems


def literal_problems(text: str, registry: Registry) -> list[Problem]:
    return [Problem(0, f"literal not found in README.md: '{e.label()}'") for e in registry.entries
            if e.kind == "literal" and not re.search(_literal(e.text), text, re.S)]


def check(readme: Path = README, registry_path: Path = REGISTRY) -> list[Problem]:
    """Everything wrong with ``readme`` against its registry and the committed sources."""
    registry = Registry.load(registry_path)
    text = readme.read_text()
    expected, problems = render(text, registry, Resolver(registry))
    if expected != text:

        old_lines, new_lines = text.splitlines(), expected.splitlines()
        matcher = difflib.SequenceMatcher(a=old_lines, b=new_lines, autojunk=False)
        for tag, a0, a1, b0, b1 in matcher.get_opcodes():
            if tag == "equal":
                continue
            was = " / ".join(line.strip() for line in old_lines[a0:a1])[:300] or "(nothing)"
            wanted = " / ".join(line.strip() for line in new_lines[b0:b1])[:300] or "(nothing)"
            problems.append(Problem(a0 + 1, f"differs from its sources:\n    README:  {was}\n    sources: {wanted}"))
    problems += literal_problems(text, registry)
    problems += unsourced(text, registry)
    for name in document_block_renderers():
        expected, doc_problems = render_document(REPO / name, Resolver(registry))
        problems += doc_problems
        if expected != (REPO / name).read_text():
            problems.append(Problem(0, f"{name}: a generated block differs from its sources (docs/measured/); run "
                                       "scripts/readme-figures to regenerate"))
    return problems


# -- fresh runs ---------------------------------------------------------------------------

@dataclasses.dataclass
class Drift:
    entry: Entry
    value: Value
    committed: Any
    fresh: Any
    excuse: str | None

    def __str__(self) -> str:
        verdict = f"EXCUSED ({self.excuse})" if self.excuse else "FAILED"
        return (f"{verdict}: '{self.entry.label()}' {{{self.value.name}}} = {self.value.render(self.fresh)} now, "
                f"README {self.value.render(self.committed)} ({self.value.tol} allowed"
                + (f"; {self.value.expr}" if self.entry.kind == "block" else "") + ")")


def compare_fresh(registry: Registry, fresh: Mapping[str, Path]) -> tuple[list[Drift], int]:
    """Each value whose sources all have a fresh file: fresh vs committed, within its
    tolerance. Returns the drifts and the number of values compared."""
    committed, now = Resolver(registry), Resolver(registry, fresh)
    drifts, compared = [], 0
    for entry in registry.entries:
        for value in entry.values.values():
            names = value.sources() - BUILT_IN
            if not names or not names <= set(fresh) or value.fmt == "s":
                continue
            a, b = value.evaluate(committed), value.evaluate(now)
            compared += 1
            if a is None or b is None:
                if (a is None) != (b is None):
                    drifts.append(Drift(entry, value, a, b, None))
                continue
            if value.tol.holds(float(a), float(b), value.last_digit(float(a))):
                continue
            drifts.append(Drift(entry, value, a, b, _excuse(registry, value, committed, now, names)))
    block_drifts, block_compared = _compare_blocks(registry, committed, now, fresh)
    return drifts + block_drifts, compared + block_compared


def _compare_blocks(registry: Registry, committed: Resolver, now: Resolver,
                    fresh: Mapping[str, Path]) -> tuple[list[Drift], int]:
    """Each generated block whose source was re-run: the values at its ``compare`` paths
    (a timing block: the figures, not the run's sizes), else every number of its rendering,
    fresh against committed, within the block's tolerance."""
    renderers = block_renderers()
    drifts, compared = [], 0
    for name, (source, tol, paths) in registry.blocks.items():
        if source not in fresh:
            continue
        entry = Entry("block", f"block {name}", {})
        if paths:
            for item in paths:
                path, _, own = item.partition(" ~")        # "path ~x10": a tolerance of its own
                tolerance = Tolerance.parse(own) if own else tol
                value = Value(path, f"{source}:{path}", fmt=".3g", tol=tolerance, timing=tolerance.kind != "digits")
                a, b = value.evaluate(committed), value.evaluate(now)
                compared += 1
                if a is None or b is None or not tolerance.holds(float(a), float(b), 0.0):
                    drifts.append(Drift(entry, value, a, b, _excuse(registry, value, committed, now, {source})))
            continue
        old = _NUMBER_RE.findall(renderers[name](committed))
        new = _NUMBER_RE.findall(renderers[name](now))
        value = Value(name, f"{source}:", fmt="g", tol=tol, timing=tol.kind != "digits")
        if len(old) != len(new):
            drifts.append(Drift(entry, value, len(old), len(new), None))
            continue
        for a, b in zip(old, new):
            x, y = (float(t.replace("−", "-").replace(",", "")) for t in (a, b))
            compared += 1
            places = len(a.partition(".")[2].partition("e")[0])
            unit = 10.0 ** -places
            if not tol.holds(x, y, unit):
                drifts.append(Drift(entry, dataclasses.replace(value, fmt=f".{places}f"), x, y,
                                    _excuse(registry, value, committed, now, {source})))
    return drifts, compared


def _optional(document, path: str, where: str):
    """A run's load, or None when it was recorded before its source measured one."""
    try:
        return lookup(document, path, where)
    except FigureError:
        return None


def _excuse(registry: Registry, value: Value, committed: Resolver, now: Resolver, names: set[str]) -> str | None:
    """A timing value may drift when the re-run was measured at another load or on another
    machine; the reason is printed with the figure."""
    if not value.timing:
        return None
    for name in sorted(names):
        source = registry.sources[name]
        if source.deterministic:
            return None
        reasons = []
        if source.load:
            load_then = _optional(committed.document(name), source.load, name)
            load_now = _optional(now.document(name), source.load, name)
            if load_now is not None and load_then is not None and abs(load_now - load_then) >= LOAD_EXCUSE:
                reasons.append(f"1-min load {load_now:.1f} now vs {load_then:.1f} in the quoted run")
        if source.machine:
            cpu_then = lookup(committed.document(name), source.machine, name)
            cpu_now = lookup(now.document(name), source.machine, name)
            if cpu_then != cpu_now:
                reasons.append(f"other machine: {cpu_now} (quoted: {cpu_then})")
        if reasons:
            return "; ".join(reasons)
    return None


def fresh_files(registry: Registry, artifacts: Path | None, run_deterministic: bool,
                work: Path) -> dict[str, Path]:
    """Fresh copies of the sources: CI's artifacts (``fresh`` names), and the deterministic
    sources re-run now into ``work``."""
    found = {}
    for name, source in registry.sources.items():
        if source.deterministic and run_deterministic:
            found[name] = source.run(work / name)
        elif artifacts is not None and source.fresh and (artifacts / source.fresh).exists():
            fresh = artifacts / source.fresh
            if source.files:
                try:
                    fresh = source.merge(fresh, work / f"{name}.json")
                except FigureError as exc:
                    print(f"fresh {name}: {exc}", file=sys.stderr)
                    continue
            found[name] = fresh
    return found


# -- command line -------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:

    parser = argparse.ArgumentParser(prog="readme-figures", description=__doc__.split("\n\n")[0],
                                     epilog="Without options: rewrite README.md from the committed sources.")
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if README.md differs from its sources or has a number without one")
    parser.add_argument("--refresh", nargs="+", metavar="SOURCE",
                        help="run these sources' commands and commit their JSON to docs/measured/ ('all' for every one)")
    parser.add_argument("--fresh", type=Path, metavar="DIR",
                        help="compare the sources CI re-ran (their JSON under DIR) with the committed ones")
    parser.add_argument("--run-deterministic", action="store_true",
                        help="re-run the deterministic sources (simulate, demo, ...) and compare them too")
    parser.add_argument("--list", action="store_true", help="every registered value with its source and tolerance")
    parser.add_argument("--readme", type=Path, default=README, help=argparse.SUPPRESS)
    parser.add_argument("--registry", type=Path, default=REGISTRY, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    try:
        registry = Registry.load(args.registry)
        if args.list:
            resolve = Resolver(registry)
            for entry in registry.entries:
                for value in entry.values.values():
                    print(f"{value.render(value.evaluate(resolve)):>12}  {value.expr}  [{value.tol}]  "
                          f"in '{entry.label()}'")
            return 0
        if args.refresh:
            names = list(registry.sources) if args.refresh == ["all"] else args.refresh
            for name in names:
                if name not in registry.sources:
                    print(f"error: no source '{name}' (known: {', '.join(registry.sources)})", file=sys.stderr)
                    return 2
                source = registry.sources[name]
                print(f"{name}: {' && '.join(source.commands)}", flush=True)
                with tempfile.TemporaryDirectory() as tmp:
                    made = source.run(Path(tmp))
                    source.file.parent.mkdir(parents=True, exist_ok=True)
                    source.file.write_text(without_machine_paths(made.read_text()))
                print(f"  -> {source.file.relative_to(REPO)}")
        if args.check or args.fresh or args.run_deterministic:
            failed = False
            if args.check:
                problems = check(args.readme, args.registry)
                for problem in problems:
                    print(problem, file=sys.stderr)
                if problems:
                    print(f"{len(problems)} problem(s): fix README.md or docs/readme-figures.toml, or run "
                          "scripts/readme-figures to regenerate", file=sys.stderr)
                failed |= bool(problems)
            if args.fresh or args.run_deterministic:
                with tempfile.TemporaryDirectory() as tmp:
                    Path(tmp).mkdir(exist_ok=True)
                    fresh = fresh_files(registry, args.fresh, args.run_deterministic, Path(tmp))
                    drifts, compared = compare_fresh(registry, fresh)
                for drift in drifts:
                    print(drift, file=sys.stderr if drift.excuse is None else sys.stdout)
                hard = [d for d in drifts if d.excuse is None]
                print(f"fresh runs of {', '.join(sorted(fresh)) or 'no source'}: {compared} values compared, "
                      f"{len(hard)} drifted beyond their tolerance, {len(drifts) - len(hard)} timing drifts excused")
                failed |= bool(hard)
            return 1 if failed else 0
        if True:
            text = args.readme.read_text()
            new, problems = render(text, registry, Resolver(registry))
            for problem in problems:
                print(problem, file=sys.stderr)
            if new != text:
                args.readme.write_text(new)
                print(f"{args.readme.name} rewritten from its sources")
            for name in document_block_renderers():
                doc_new, doc_problems = render_document(REPO / name, Resolver(registry))
                problems += doc_problems
                for problem in doc_problems:
                    print(problem, file=sys.stderr)
                if doc_new != (REPO / name).read_text():
                    (REPO / name).write_text(doc_new)
                    print(f"{name} rewritten from its sources")
            return 1 if problems else 0
    except FigureError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(run_cli(main))
