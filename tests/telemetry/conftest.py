"""Fixtures of the telemetry tests: a free port, a listening and a connecting session."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from telemetry_helpers import connecting_session, free_port, listening_session

from antishuffle.telemetry.session import TelemetrySession


@pytest.fixture
def port() -> int:
    return free_port()


@pytest.fixture
def listening(port: int) -> Iterator[TelemetrySession]:
    with listening_session(port) as session:
        yield session


@pytest.fixture
def connecting(listening: TelemetrySession, port: int) -> Iterator[TelemetrySession]:
    with connecting_session(port) as session:
        yield session
