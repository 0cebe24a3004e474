"""How fast the tests' simulated robot moves.

The end-to-end tests (``cellctl run``, the commissioning from the world's truth, the
OPC UA and drip runs) wait mostly on robot motion, and they check what the cell does,
not how long the robot takes.  Their simulated robot runs every move and stop ramp in
``1/TIME_SCALE`` of its real time (the UR emulator's ``time_scale``: speed x k,
acceleration x k^2, the same paths and poses; docs/UR_EMULATOR.md).  Tests that need
the robot caught mid-move (a fault injected during a move, a Ctrl-C during the wizard's
grid) keep real time, as do the benchmarks, which measure cycle times.
"""

from __future__ import annotations

#: moves take a quarter of their real time: the cell's vacuum settle (50 ms in the fast
#: configs) still far outlasts the world's 100 Hz poll of the gripper
TIME_SCALE = 4.0
ROBOT_URL = f"sim://ur?time_scale={TIME_SCALE:g}"
