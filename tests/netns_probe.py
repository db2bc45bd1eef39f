"""The private network namespace of the cross-process tests (``antishuffle.netns``): the
command that runs a process in one, and why this machine cannot give one (or None)."""

from __future__ import annotations

from antishuffle.netns import NETNS_COMMAND, private_netns_problem

__all__ = ["NETNS_COMMAND", "private_netns_problem"]
