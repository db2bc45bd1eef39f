"""The base both services stand on, and the applications on top of it (antishuffle/apps/).

Three layers (pyproject.toml's import-linter contracts enforce them; README "Where the code
lives" is generated from these docstrings):

    antishuffle/apps/     applications: the CLI, demo, simulate, batch, replay, record, calib,
                          plots, reports and metrics, the offline and the bus loop, bench
    ecu/, plant_sim/      the two services; neither imports the other or an application
    antishuffle/          the base, imported by both services:
        bus/              the bus contract: DBC, E2E, codec, receive monitor, bus opening
        physics/          the driveline, tyre and vehicle equations (paper eq. 1)
        config/           TOML schemas and loading (one StrictModel), the TOML writer
        telemetry/        Zenoh telemetry: schema, sessions, sinks, publisher, subscriber
        timing/           log loading and decoding, timing analysis and assertions
        xcp/              the XCP slave: protocol, seed & key, DAQ, UDP and CAN transports, A2L text
        buslog.py         writing bus logs (MF4 with the DBC embedded)
        deferred_mf4.py   asammdf imported by a service only when it is asked for an MF4
        command.py        one command module as a process: parser, BLAS thread, errors
        errors.py         the errors a user can fix (one line, exit code 2)
        outputs.py        a command's output paths checked before its work (never its input)
        faults.py         fault injection between a service and its bus
        service_support.py  bus, frame log and telemetry set-up of a service process
        shutdown.py       signals become a stop flag
        ratekeeper.py     a fixed-rate loop on the monotonic clock
        histogram.py      percentiles in fixed memory
        cycle_stages.py   the duration of each stage of a service's cycle, in fixed memory
        kernel_cache.py   whether the compiled kernels are cached (the warm-up's stamp)
        memory.py         a process's resident memory (/proc)
        netns.py          the loopback-only network namespace for udp_multicast
        resources.py      where the shipped data is (wheel or checkout)
        runtime.py        process-wide runtime settings (one BLAS thread)
"""

__version__ = "0.1.0"
