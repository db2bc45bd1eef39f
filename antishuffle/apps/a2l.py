"""Write the A2L file (ASAM MCD-2 MC) of the ECU for a calibration tool.

Every calibration parameter ``antishuffle calib get`` lists becomes a CHARACTERISTIC (address,
FLOAT64 or ULONG, limits, unit), every telemetry signal a MEASUREMENT (FLOAT32, ULONG or an
enumeration) for polling or DAQ on the 20 ms event, and the IF_DATA XCP describes the slave on
both transports: XCP on UDP at the [xcp.udp] address of the service config, XCP on CAN with the
DBC's XCP_Command / XCP_Response identifiers.  The description follows the ECU tuning file the
service config names, so regenerate the A2L when the regimes of that file change.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from antishuffle.bus import load_database
from antishuffle.bus.dbc import xcp_frame_ids
from antishuffle.resources import config_file
from antishuffle.xcp.a2l import render
from ecu.calibration.parameter_set import CalibrationSet
from ecu.config import load_ecu_settings
from ecu.service_config import ecu_config_file, load_ecu_service_config
from ecu.xcp_a2l import DEFAULT_CAN_BAUDRATE, ecu_a2l


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, metavar="FILE", help="the A2L file to write")
    parser.add_argument("--config", type=Path, default=None,
                        help="ECU service config (default: config/services/ecu-virtual.toml)")
    parser.add_argument("--can-baudrate", type=int, default=DEFAULT_CAN_BAUDRATE,
                        help=f"BAUDRATE of XCP_ON_CAN (default {DEFAULT_CAN_BAUDRATE})")


def run(args: argparse.Namespace) -> int:
    path = args.config or config_file("services", "ecu-virtual.toml")
    service = load_ecu_service_config(path)
    settings = load_ecu_settings(ecu_config_file(path, service))
    calibration = CalibrationSet.from_settings(settings)
    udp = service.xcp.udp
    module = ecu_a2l(calibration, udp=(udp.host, udp.port or 5555), can=xcp_frame_ids(load_database()),
                     can_baudrate=args.can_baudrate)
    text = render(module)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="ascii")
    except OSError as exc:
        print(f"antishuffle a2l: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    print(f"antishuffle a2l: {args.out}: {len(module.characteristics)} characteristics, "
          f"{len(module.measurements)} measurements, XCP on UDP {udp.host}:{udp.port or 5555} and on CAN")
    return 0
