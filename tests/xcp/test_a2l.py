"""`antishuffle a2l` writes an A2L that two independent parsers read: pya2ldb (its
characteristics, measurements, limits, addresses) and a2ltool (strict; its IF_DATA against the
file's A2ML; the XCP settings).  Every calibration parameter is in it, at the address the ECU
answers on."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from antishuffle.apps.cli import main as cli_main
from ecu.calibration.parameter_set import CalibrationSet
from ecu.xcp_layout import calibration_layout, measurement_layout

import pya2l  # noqa: E402 - pya2ldb, in the test extras
A2LTOOL = shutil.which("a2ltool") or str(Path(sys.executable).with_name("a2ltool"))


@pytest.fixture(scope="module")
def a2l_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("a2l") / "ecu.a2l"
    assert cli_main(["a2l", "--out", str(path)]) == 0
    return path


def _parse(path: Path):
    import pya2l.model as model

    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False, loglevel="ERROR")
    return session, model


def a2l_parameter_keys(path: Path) -> dict[str, object]:
    """Calibration key -> the CHARACTERISTIC pya2ldb read, from its long identifier "key: ..."."""
    session, model = _parse(path)
    return {c.longIdentifier.split(":", 1)[0]: c for c in session.query(model.Characteristic).all()}


def test_every_calibration_parameter_is_a_characteristic_at_its_address(a2l_file, settings):
    calibration = CalibrationSet.from_settings(settings)     # the table `calib get` answers from
    found = a2l_parameter_keys(a2l_file)
    missing = sorted(set(calibration.parameters) - set(found))
    assert not missing, f"parameters calib get lists but the A2L lacks: {missing}"
    assert set(found) == set(calibration.parameters)
    for cell in calibration_layout(calibration.parameters):
        c = found[cell.key]
        assert c.name == cell.name and c.address == cell.address
        assert c.type == ("VAL_BLK" if cell.count > 1 else "VALUE")
        if cell.count > 1:
            assert list(c.matrix_dim.numbers) == [cell.count]
        p = cell.parameter
        assert (c.lowerLimit, c.upperLimit) == ((-p.high, p.high) if p.kind == "weight3" else (p.low, p.high))


def test_the_check_fails_when_a_parameter_is_missing(a2l_file, tmp_path):
    text = a2l_file.read_text()
    block = re.search(r"    /begin CHARACTERISTIC regimes\.wet\.R .*?/end CHARACTERISTIC\n", text, re.S)
    pruned = tmp_path / "pruned.a2l"
    pruned.write_text(text.replace(block.group(0), ""))
    assert "regimes/wet/R" not in a2l_parameter_keys(pruned)


def test_measurements_units_and_enumerations(a2l_file, settings):
    from pya2l.api.inspect import Measurement

    session, model = _parse(a2l_file)
    signals = measurement_layout([r.name for r in settings.regimes])
    names = {m.name: m for m in session.query(model.Measurement).all()}
    assert set(names) == {s.name for s in signals}
    for signal in signals:
        m = names[signal.name]
        assert m.ecu_address.address == signal.address and m.datatype == signal.a2l_type
    comp = Measurement(session, "compensation_nm")
    assert comp.compuMethod.unit == "N m"
    regime = Measurement(session, "regime")
    assert regime.compuMethod.conversionType == "TAB_VERB"
    assert "wet" in str(regime.compuMethod.tab_verb)


def test_no_error_from_pya2ldbs_validator(a2l_file):
    from pya2l.api.validate import Level, Validator

    session, _ = _parse(a2l_file)
    errors = [m for m in Validator(session)() if m.type == Level.ERROR]
    assert errors == []


def test_a2ltool_reads_it_strictly_and_its_if_data_by_the_a2ml(a2l_file, tmp_path):
    if not Path(A2LTOOL).exists():
        pytest.fail("a2ltool is in the test extras: pip install -e '.[test]'")
    check = subprocess.run([A2LTOOL, "--check", "--strict", str(a2l_file)], capture_output=True, text=True)
    assert check.returncode == 0 and "No problems found" in check.stdout, check.stdout + check.stderr
    cleaned = tmp_path / "cleaned.a2l"
    subprocess.run([A2LTOOL, str(a2l_file), "--ifdata-cleanup", "-o", str(cleaned)], check=True, capture_output=True)
    assert "/begin IF_DATA XCP" in cleaned.read_text()            # an IF_DATA its A2ML cannot parse is dropped
    xcp = subprocess.run([A2LTOOL, "--show-xcp", str(a2l_file)], capture_output=True, text=True, check=True).stdout
    assert "CAN id master: 0x7F0" in xcp and "CAN id slave: 0x7F1" in xcp
    assert "address: 127.0.0.1" in xcp and "port: 5555" in xcp


def test_if_data_a2ltool_cannot_parse_is_dropped(a2l_file, tmp_path):
    """The IF_DATA check above means something: a misspelt keyword fails it."""
    bad = tmp_path / "bad.a2l"
    bad.write_text(a2l_file.read_text().replace("CAN_ID_MASTER 0x7F0", "CAN_ID_MASTRE 0x7F0"))
    cleaned = tmp_path / "bad-cleaned.a2l"
    subprocess.run([A2LTOOL, str(bad), "--ifdata-cleanup", "-o", str(cleaned)], check=True, capture_output=True)
    assert "/begin IF_DATA XCP" not in cleaned.read_text()


def test_the_readme_example_uses_the_address_of_regimes_wet_r(settings):
    from ecu.calibration.parameter_set import CalibrationSet as _Set

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    found = re.search(r"wet_r = (0x[0-9A-Fa-f]+)\s+# regimes\.wet\.R", readme)
    cells = {c.key: c for c in calibration_layout(_Set.from_settings(settings).parameters)}
    assert found and int(found.group(1), 16) == cells["regimes/wet/R"].address
