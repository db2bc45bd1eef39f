"""Read and change a running ECU's calibration over Zenoh; save, load and compare calibration files.

    antishuffle calib get [KEY ...]            live values with units (KEY may use * and **)
    antishuffle calib set KEY VALUE [KEY VALUE ...]
                                               VALUE is JSON (0.4, [10, 100, 200]); several
                                               pairs are applied together, in one ECU cycle
    antishuffle calib save FILE [--force]      the live calibration as an ecu.toml-compatible file
                                               (in an existing folder; --force overwrites FILE)
    antishuffle calib load FILE                write every calibratable value of FILE that
                                               differs from the live one, in one cycle
    antishuffle calib diff A [B]               compare two calibration files (no B: A with the live ECU)
    antishuffle calib watch [--count N] [--duration S]
                                               print the ECU's change log as changes happen

A calibration file is a complete config/ecu.toml (the ECU loads it at start when its service
config's ``ecu_config`` names it); ``save`` rewrites vehicle_file and roads_file so that they
still point at the same files from where it is saved.  Settings that are not calibratable
online (vehicle and road models, period, reference, estimator initialization) are listed by
``load`` and ``diff`` but never written.

Options (after ACTION): ``--config`` (default config/calibration/writer-client.json5: mutual TLS to
tls/127.0.0.1:7448 with the calib-writer certificate), ``--timeout``,
``--source``, ``--json``.  Exit status: 0 done (``diff``: no
difference), 1 rejected, no answer, or (``diff``) differences, 2 bad usage or configuration.
"""

from __future__ import annotations

import argparse
import contextlib
import getpass
import json
import queue
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import zenoh

from antishuffle.command import run_cli
from antishuffle.config.loader import ConfigError, read_toml, validate_model
from antishuffle.config.toml_writer import dumps_toml
from antishuffle.resources import config_file
from antishuffle.shutdown import stop_on_signals
from antishuffle.telemetry.session import TelemetryConfigError, TelemetryConnectError, open_session
from ecu.calibration.documents import relocate_document, with_absolute_files
from ecu.calibration.service import (
    BATCH_KEY,
    CHANGES_KEY,
    DOCUMENT_KEY,
    PARAMS_PREFIX,
    RESULTS_KEY,
    tls_file_overrides,
)
from ecu.calibration.table import diff_documents
from ecu.config import EcuConfig

DEFAULT_CONFIG = ("calibration", "writer-client.json5")
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _common_options() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--config", type=Path, default=None, metavar="JSON5",
                        help="Zenoh client config (default: config/calibration/writer-client.json5)")
    common.add_argument("--timeout", type=_positive_float, default=3.0, metavar="S",
                        help="how long to wait for the ECU's answer (default 3 s)")
    common.add_argument("--source", default=None,
                        help="who is writing, for the ECU's change log (default: user@host)")
    common.add_argument("--json", action="store_true", help="print answers as JSON lines")
    return common


def add_arguments(parser: argparse.ArgumentParser) -> None:
    common = _common_options()
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    p = sub.add_parser("get", parents=[common], help="print live values")
    p.add_argument("keys", nargs="*", metavar="KEY", help="parameter keys or key expressions (default: all)")
    p = sub.add_parser("set", parents=[common], help="change parameters of the running ECU")
    p.add_argument("pairs", nargs="+", metavar="KEY VALUE", help="a key and its new value as JSON, repeatable")
    p = sub.add_parser("save", parents=[common], help="write the live calibration as an ecu.toml-compatible file")
    p.add_argument("file", type=Path)
    p.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    p = sub.add_parser("load", parents=[common], help="write a calibration file's values to the running ECU")
    p.add_argument("file", type=Path)
    p.add_argument("--dry-run", action="store_true", help="only print what would change")
    p = sub.add_parser("diff", parents=[common], help="compare two calibration files, or one with the live ECU")
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path, nargs="?", default=None, help="(without B: the live ECU)")
    p = sub.add_parser("watch", parents=[common], help="print each change the ECU applies (its change log)")
    p.add_argument("--count", type=int, default=None, metavar="N", help="stop after N changes")
    p.add_argument("--duration", type=_positive_float, default=None, metavar="S", help="stop after S seconds")


# -- talking to the ECU --------------------------------------------------------------------

class NoAnswer(RuntimeError):
    pass


class EcuLink:
    """A client session to the ECU's calibration endpoint."""

    def __init__(self, config: Path, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.session = open_session(config, overrides=tls_file_overrides(config))
        self._results: queue.SimpleQueue = queue.SimpleQueue()
        self._subscriber = None

    def close(self) -> None:
        if self._subscriber is not None:
            with contextlib.suppress(Exception):
                self._subscriber.undeclare()
        self.session.close()

    def query(self, key: str) -> list[dict[str, Any]]:
        replies, errors = [], []
        for reply in self.session.zenoh.get(key, timeout=self.timeout_s):
            if reply.ok is not None:
                replies.append(json.loads(reply.ok.payload.to_bytes()))
            else:
                errors.append(json.loads(reply.err.payload.to_bytes()).get("error", "error"))
        if not replies:
            raise NoAnswer("; ".join(errors) or f"no answer to {key} within {self.timeout_s:g} s "
                                                "(is the ECU running with [calibration] enabled?)")
        return replies

    def document(self) -> dict[str, Any]:
        return self.query(DOCUMENT_KEY)[0]

    def write(self, changes: dict[str, Any], source: str) -> dict[str, Any]:
        """Put the write, wait for its result (subscribed first, so it cannot be missed)."""
        request_id = uuid.uuid4().hex
        if self._subscriber is None:
            def on_result(sample: zenoh.Sample) -> None:  # Zenoh's thread: decode and queue only
                with contextlib.suppress(ValueError):
                    self._results.put(json.loads(sample.payload.to_bytes()))

            self._subscriber = self.session.zenoh.declare_subscriber(RESULTS_KEY, on_result)
        if len(changes) == 1:
            (key, value), = changes.items()
            put_key, payload = f"{PARAMS_PREFIX}/{key}", value
        else:
            put_key, payload = BATCH_KEY, {"changes": changes}
        # the source id names this session, so that the ECU finds the certificate CN of its link
        self.session.zenoh.put(put_key, json.dumps(payload), encoding=zenoh.Encoding.APPLICATION_JSON,
                               attachment=json.dumps({"request_id": request_id, "source": source}),
                               source_info=zenoh.SourceInfo(self._subscriber.id, 0))
        deadline = time.monotonic() + self.timeout_s
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                result = self._results.get(timeout=remaining)
            except queue.Empty:
                break
            if result.get("request_id") == request_id:
                return result
        raise NoAnswer(f"no result within {self.timeout_s:g} s: the ECU is not running or not cycling, or "
                       "Zenoh's access control dropped the write (this identity may not write)")


# -- formatting ----------------------------------------------------------------------------

def _value_text(value: Any) -> str:
    return repr(value) if isinstance(value, float) else json.dumps(value, separators=(", ", ": "))


def _print_params(params: list[dict[str, Any]]) -> None:
    width = max(len(p["key"]) for p in params)
    for p in sorted(params, key=lambda p: p["key"]):
        low, high = p["limits"]
        print(f"{p['key']:<{width}}  {_value_text(p['value']):<22} {p['unit']:<12} [{low:g}, {high:g}]  "
              f"{p['description']}")


def _print_result(result: dict[str, Any]) -> None:
    status = result["status"]
    if status == "applied":
        print(f"applied at cycle {result['cycle']} (t = {result['t_s']:.3f} s), "
              f"{result['change_count']} change(s) since start:")
        for c in result["changes"]:
            print(f"  {c['key']}: {_value_text(c['old'])} -> {_value_text(c['new'])} {c['unit']}")
    elif status == "unchanged":
        print("unchanged: the values are the ones in force")
    else:
        print(f"rejected: {result['reason']}", file=sys.stderr)


def _print_diff(changes, others, a_name: str, b_name: str) -> None:
    for c in changes:
        print(f"{c.key}: {_value_text(c.old)} ({a_name}) -> {_value_text(c.new)} ({b_name}) {c.unit}")
    for path in others:
        print(f"{path}: differs (not calibratable online: takes a restart)")


# -- actions -------------------------------------------------------------------------------

def _parse_pairs(pairs: list[str]) -> dict[str, Any]:
    if len(pairs) % 2:
        raise ValueError("set takes KEY VALUE pairs")
    changes = {}
    for key, text in zip(pairs[::2], pairs[1::2]):
        try:
            changes[key.strip("/")] = json.loads(text)
        except (ValueError, RecursionError):
            shown = text if len(text) <= 40 else f"{text[:30]}... ({len(text)} characters)"
            raise ValueError(f"{key}: the value {shown!r} is not JSON (a number, or a list like [1, 2, 3])") from None
    return changes


def _default_source() -> str:
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = "unknown"
    return f"{user}@{socket.gethostname()}"


def _read_document(path: Path) -> dict[str, Any]:
    """A calibration file, validated, its file references made absolute (for comparisons)."""
    document = read_toml(path)
    validate_model(EcuConfig, document, path)
    return with_absolute_files(document, path)


def _live_document(link: EcuLink) -> dict[str, Any]:
    answer = link.document()
    return with_absolute_files(answer["document"], Path(answer["source"]))


def _watch(link: EcuLink, count: int | None, duration_s: float | None, as_json: bool) -> int:
    records: queue.SimpleQueue = queue.SimpleQueue()

    def on_change(sample) -> None:  # Zenoh's thread: decode and queue only
        with contextlib.suppress(ValueError):
            records.put(json.loads(sample.payload.to_bytes()))

    subscriber = link.session.zenoh.declare_subscriber(CHANGES_KEY, on_change)
    seen = 0
    deadline = None if duration_s is None else time.monotonic() + duration_s
    print(f"watching {CHANGES_KEY}", file=sys.stderr, flush=True)
    try:
        with stop_on_signals() as stop:
            while not stop.is_set() and (count is None or seen < count):
                if deadline is not None and time.monotonic() >= deadline:
                    break
                try:
                    c = records.get(timeout=0.1)
                except queue.Empty:
                    continue
                seen += 1
                if as_json:
                    print(json.dumps(c), flush=True)
                else:
                    print(f"t = {c['t_s']:.3f} s cycle {c['cycle']}: {c['key']} {_value_text(c['old'])} -> "
                          f"{_value_text(c['new'])} {c['unit']} (by {c.get('writer') or 'unknown'}, {c['source']}; "
                          f"change {c['change_count']})",
                          flush=True)
    finally:
        subscriber.undeclare()
    return EXIT_OK


def _save_target_problem(target: Path, force: bool) -> str | None:
    """Why ``target`` cannot take a saved calibration (checked before the ECU is asked), or
    None. Its folder must exist: a typo in it is not silently made into new folders."""
    if target.is_dir():
        return f"{target} is a folder: name the file, e.g. {target / 'calibration.toml'}"
    if not target.parent.is_dir():
        return f"{target.parent} is no folder (create it, or save elsewhere)"
    if target.exists() and not force:
        return f"{target} exists (--force overwrites it)"
    return None


def _save(link: EcuLink, target: Path) -> int:
    answer = link.document()
    document = relocate_document(answer["document"], Path(answer["source"]), target)
    stamp = time.strftime("%Y-%m-%d %H:%M:%S %z")
    header = (f"Calibration saved by `antishuffle calib save` on {stamp}\n"
              f"from the ECU running {answer['source']} ({answer['change_count']} online change(s) since start).\n"
              "A complete ecu.toml: name it in a service config's ecu_config to start the ECU with it.")
    try:
        target.write_text(dumps_toml(document, header))
    except OSError as exc:  # permission denied, a full disk, ...
        print(f"antishuffle calib: cannot write {target}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    _read_document(target)  # what was written loads
    print(f"saved {target}")
    return EXIT_OK


def _load(link: EcuLink, path: Path, source: str, dry_run: bool) -> int:
    changes, others = diff_documents(_live_document(link), _read_document(path))
    for other in others:
        print(f"{other}: differs, not calibratable online (takes a restart): skipped", file=sys.stderr)
    if not changes:
        print("no calibratable value differs from the live ECU")
        return EXIT_OK
    missing = [c.key for c in changes if c.new is None or c.old is None]
    if missing:
        print(f"error: the regimes differ ({', '.join(missing)}): not calibratable online", file=sys.stderr)
        return EXIT_FAILED
    if dry_run:
        _print_diff(changes, [], "live", str(path))
        return EXIT_OK
    result = link.write({c.key: c.new for c in changes}, source)
    _print_result(result)
    return EXIT_OK if result["status"] != "rejected" else EXIT_FAILED


def run(args: argparse.Namespace) -> int:
    if args.action == "diff" and args.b is not None:  # two files: no ECU needed
        changes, others = diff_documents(_read_document(args.a), _read_document(args.b))
        _print_diff(changes, others, str(args.a), str(args.b))
        return EXIT_OK if not (changes or others) else EXIT_FAILED
    try:
        changes = _parse_pairs(args.pairs) if args.action == "set" else None
    except ValueError as exc:
        print(f"antishuffle calib: {exc}", file=sys.stderr)
        return EXIT_USAGE
    problem = _save_target_problem(args.file, args.force) if args.action == "save" else None
    if problem is not None:
        print(f"antishuffle calib: {problem}", file=sys.stderr)
        return EXIT_USAGE
    config = args.config or config_file(*DEFAULT_CONFIG)
    source = args.source or _default_source()
    try:
        link = EcuLink(config, args.timeout)
    except (ConfigError, TelemetryConfigError, FileNotFoundError) as exc:
        print(f"antishuffle calib: bad Zenoh config: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except TelemetryConnectError as exc:
        print(f"antishuffle calib: {exc}\n(is the ECU running with [calibration] enabled? "
              "is this client's certificate signed by the ECU's CA?)", file=sys.stderr)
        return EXIT_FAILED
    try:
        if args.action == "get":
            params: list[dict[str, Any]] = []
            for key in args.keys or ["**"]:
                params += link.query(f"{PARAMS_PREFIX}/{key.strip('/')}")
            if args.json:
                for p in params:
                    print(json.dumps(p))
            else:
                _print_params(params)
            return EXIT_OK
        if args.action == "set":
            result = link.write(changes, source)
            if args.json:
                print(json.dumps(result))
            else:
                _print_result(result)
            return EXIT_OK if result["status"] != "rejected" else EXIT_FAILED
        if args.action == "save":
            return _save(link, args.file)
        if args.action == "load":
            return _load(link, args.file, source, args.dry_run)
        if args.action == "watch":
            return _watch(link, args.count, args.duration, args.json)
        if args.action == "diff":
            changes, others = diff_documents(_read_document(args.a), _live_document(link))
            _print_diff(changes, others, str(args.a), "live")
            return EXIT_OK if not (changes or others) else EXIT_FAILED
        raise AssertionError(args.action)
    except NoAnswer as exc:
        print(f"antishuffle calib: {exc}", file=sys.stderr)
        return EXIT_FAILED
    finally:
        link.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="antishuffle calib", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(run_cli(main))
