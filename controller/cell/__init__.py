"""The cell controller: PackML state machine, PLC handshake, recipes, alignment.

Modules: :mod:`machine` (outer states), :mod:`controller` (PLC loop),
:mod:`jobs` (cycle/reset/clear jobs), :mod:`plc_io` (register I/O),
:mod:`runtime` (cancel token, worker), :mod:`motion` (guarded robot moves),
:mod:`cameras` (grabs with retries), :mod:`calstore` (calibration files),
:mod:`recipe` (sub-state runner), :mod:`recipe_dp`, :mod:`recipe_drip`,
:mod:`alignment` (plate/target maths), :mod:`diagram` (mermaid),
:mod:`session` (devices from a config).
"""
