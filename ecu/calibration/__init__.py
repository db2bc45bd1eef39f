"""Online calibration of the running ECU, one job per module:

    table.py          the parameter table: keys, kinds, units, calibration limits; values by
                      path; the differences between two documents
    checks.py         the value checks of a write (type, shape, limits), ``CalibrationError``
    parameter_set.py  ``CalibrationSet``: a configuration document, its settings, a validated change
    documents.py      an ecu.toml document's file references, made absolute or re-pointed
    exchange.py       the hand-over of a validated set from the calibration thread to the 50 Hz
                      task; ``submit``, the one decision point of every writer (Zenoh, XCP)
    writes.py         a write as it arrives (key, payload bytes) to its decision, never raising
    service.py        the Zenoh side: reads, guarded writes, the change log

All but service.py are free of Zenoh and of file output, so they are tested directly.  The
command line is antishuffle/apps/calib.py; the controller carries its state across a change
itself (``AntiShuffleController.recalibrated``).
"""
