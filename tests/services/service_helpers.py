"""Helpers of the service tests (imported by name: a conftest module is not importable
from two test directories at once)."""

from __future__ import annotations

import math

# The bus quantizes (wheel speed 0.005 rad/s, engine speed 0.25 rpm, torques 0.05-0.1 Nm):
# a bus run may differ from offline by this much relative, plus an absolute floor per metric.
ABS_FLOOR = {"shuffle_rms": 0.005, "residual_rms": 0.003, "shuffle_vs_rigid_rms": 0.005,
             "residual_vs_rigid_rms": 0.003, "overshoot": 0.02, "speed_err_rms": 0.002,
             "wheel_err_rms": 0.01, "t90": 0.02}


def assert_metrics_close(bus: dict, offline: dict, rel: float) -> None:
    problems = []
    for road, metrics in offline["segments"].items():
        for name, floor in ABS_FLOOR.items():
            a, b = bus["segments"][road][name], metrics[name]
            if a is None or b is None:
                if a is not b:
                    problems.append(f"{road}.{name}: bus {a} vs offline {b}")
                continue
            if not math.isclose(a, b, rel_tol=rel, abs_tol=floor):
                problems.append(f"{road}.{name}: bus {a:.4f} vs offline {b:.4f} (rel {rel}, abs {floor})")
    assert not problems, "bus metrics differ from offline:\n" + "\n".join(problems)
