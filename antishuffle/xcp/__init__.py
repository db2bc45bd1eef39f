"""XCP (ASAM MCD-1) slave, base layer: protocol, seed & key, DAQ, transports, A2L text.

    protocol.py    command codes, packet identifiers, error codes, resources, ``XcpError``
    seed_key.py    the documented key algorithm and the key file
    daq.py         dynamic DAQ lists and the DTOs an event produces
    slave.py       ``XcpSlave``: one command packet in, its responses out (no I/O)
    transport.py   ``UdpServer`` (XCP on Ethernet, UDP, loopback) and ``CanServer`` (python-can)
    a2l.py         writing an A2L (ASAM MCD-2 MC) description

What lies behind the addresses (which parameters, which signals, how a write is validated
and applied) belongs to the application: the ECU's binding is ``ecu/xcp_binding.py``.
"""
