"""RTDE wire protocol for the UR emulator (port 30004).

Framing (UR RTDE guide, protocol version 2): every message is
``>HB`` (total size including the 3-byte header, command byte) + payload.
The server side implemented here answers V (protocol version), v (controller
version), O (setup outputs), I (setup inputs), S (start), P (pause), accepts
U (input data packages) and streams U (output data packages) once started.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading

log = logging.getLogger(__name__)

CMD_PROTOCOL_VERSION = 86   # 'V'
CMD_CONTROLLER_VERSION = 118  # 'v'
CMD_TEXT_MESSAGE = 77       # 'M'
CMD_DATA_PACKAGE = 85       # 'U'
CMD_SETUP_OUTPUTS = 79      # 'O'
CMD_SETUP_INPUTS = 73       # 'I'
CMD_START = 83              # 'S'
CMD_PAUSE = 80              # 'P'

# RTDE type name -> struct format (big endian, no padding)
TYPE_FORMATS = {"VECTOR6D": "6d", "VECTOR3D": "3d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
                "DOUBLE": "d", "UINT64": "Q", "UINT32": "I", "INT32": "i", "UINT8": "B",
                "BOOL": "?"}

_V6 = "VECTOR6D"
OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE", "target_q": _V6, "target_qd": _V6, "target_qdd": _V6,
    "target_current": _V6, "target_moment": _V6, "actual_q": _V6, "actual_qd": _V6,
    "actual_qdd": _V6, "actual_current": _V6, "actual_current_as_torque": _V6,
    "actual_moment": _V6, "joint_control_output": _V6, "actual_TCP_pose": _V6,
    "actual_TCP_speed": _V6, "actual_TCP_force": _V6, "target_TCP_pose": _V6,
    "target_TCP_speed": _V6, "actual_digital_input_bits": "UINT64",
    "joint_temperatures": _V6, "actual_execution_time": "DOUBLE", "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32", "safety_mode": "INT32", "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D", "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE", "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE", "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE", "actual_joint_voltage": _V6,
    "actual_digital_output_bits": "UINT64", "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32", "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32", "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE", "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE", "io_current": "DOUBLE", "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32", "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE", "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE", "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE", "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32", "ft_raw_wrench": _V6, "payload": "DOUBLE",
    "payload_cog": "VECTOR3D", "payload_inertia": _V6, "script_control_line": "UINT32",
    "joint_position_deviation_ratio": "DOUBLE", "collision_detection_ratio": "DOUBLE",
}
for _i in range(48):
    OUTPUT_TYPES[f"output_int_register_{_i}"] = "INT32"
    OUTPUT_TYPES[f"output_double_register_{_i}"] = "DOUBLE"
    OUTPUT_TYPES[f"input_int_register_{_i}"] = "INT32"
    OUTPUT_TYPES[f"input_double_register_{_i}"] = "DOUBLE"

INPUT_TYPES: dict[str, str] = {
    "standard_digital_output_mask": "UINT8", "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8", "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8", "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8", "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE", "standard_analog_output_1": "DOUBLE",
    "speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": _V6, "payload_mass": "DOUBLE", "payload_cog": "VECTOR3D",
}
for _i in range(48):
    INPUT_TYPES[f"input_int_register_{_i}"] = "INT32"
    INPUT_TYPES[f"input_double_register_{_i}"] = "DOUBLE"
for _i in range(64, 128):
    INPUT_TYPES[f"input_bit_register_{_i}"] = "BOOL"


def frame(cmd: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), cmd) + payload


class Recipe:
    """A named list of variables with their struct layout."""

    def __init__(self, rid: int, names: list[str], types: list[str]):
        self.id, self.names, self.types = rid, names, types
        fmts = [TYPE_FORMATS[t] for t in types]
        self.struct = struct.Struct(">" + "".join(fmts))
        self.widths = [int(f[:-1]) if len(f) > 1 else 1 for f in fmts]

    def unpack(self, payload: bytes) -> dict:
        flat = self.struct.unpack_from(payload)
        out, k = {}, 0
        for name, w in zip(self.names, self.widths):
            out[name] = flat[k] if w == 1 else list(flat[k:k + w])
            k += w
        return out

    def pack(self, values: list) -> bytes:
        flat = []
        for v, w in zip(values, self.widths):
            if w == 1:
                flat.append(v)
            elif isinstance(v, (list, tuple)):
                flat.extend(v)
            else:  # a variable the emulator does not model: zeros of the right width
                flat.extend([v] * w)
        return self.struct.pack(*flat)


class RtdeConnection:
    """One RTDE client connection; the server streams through :meth:`stream`.

    ``model_lock`` guards ``model`` (a :class:`~mocks.ur_emulator_model.UrModel`);
    ``version`` is the (major, minor, bugfix, build) the controller reports.
    """

    def __init__(self, sock: socket.socket, model, model_lock, version, max_hz: float):
        self.sock, self.model, self.lock, self.version = sock, model, model_lock, version
        self.max_hz = max_hz
        self.output: Recipe | None = None
        self.inputs: dict[int, Recipe] = {}
        self.started = False
        self.period_s = 1.0 / max_hz
        self.next_send = 0.0
        self.send_lock = threading.Lock()
        self.closed = False
        self.pending = b""

    # -- reading --------------------------------------------------------------------
    def serve(self) -> None:
        buf = b""
        try:
            while not self.closed:
                chunk = self.sock.recv(65536)
                if not chunk:
                    break
                buf += chunk
                while len(buf) >= 3:
                    size, cmd = struct.unpack_from(">HB", buf)
                    if size < 3:
                        raise ValueError(f"bad RTDE message size {size}")
                    if len(buf) < size:
                        break
                    payload, buf = buf[3:size], buf[size:]
                    self.handle(cmd, payload)
        except (OSError, ValueError, struct.error) as exc:
            if not self.closed:
                log.debug("rtde connection ended: %s", exc)
        finally:
            self.close()

    def handle(self, cmd: int, payload: bytes) -> None:
        if cmd == CMD_PROTOCOL_VERSION:
            self.send(frame(CMD_PROTOCOL_VERSION, struct.pack(">B", 1)))
        elif cmd == CMD_CONTROLLER_VERSION:
            self.send(frame(CMD_CONTROLLER_VERSION, struct.pack(">IIII", *self.version)))
        elif cmd == CMD_SETUP_OUTPUTS:
            freq = struct.unpack_from(">d", payload)[0]
            names = [n for n in payload[8:].decode("ascii", "replace").split(",") if n]
            types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            if "NOT_FOUND" not in types:
                self.output = Recipe(1, names, types)
                hz = min(self.max_hz, freq) if freq > 0 else self.max_hz
                self.period_s = 1.0 / hz
            self.send(frame(CMD_SETUP_OUTPUTS, struct.pack(">B", 1) + ",".join(types).encode()))
        elif cmd == CMD_SETUP_INPUTS:
            names = [n for n in payload.decode("ascii", "replace").split(",") if n]
            types = [INPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            rid = 0
            if "NOT_FOUND" not in types:
                rid = len(self.inputs) + 1
                self.inputs[rid] = Recipe(rid, names, types)
            self.send(frame(CMD_SETUP_INPUTS, struct.pack(">B", rid) + ",".join(types).encode()))
        elif cmd == CMD_START:
            self.started = self.output is not None
            self.send(frame(CMD_START, struct.pack(">B", int(self.started))))
        elif cmd == CMD_PAUSE:
            self.started = False
            self.send(frame(CMD_PAUSE, struct.pack(">B", 1)))
        elif cmd == CMD_DATA_PACKAGE:
            rid = payload[0]
            recipe = self.inputs.get(rid)
            if recipe is None:
                log.debug("data package for unknown input recipe %d", rid)
                return
            values = recipe.unpack(payload[1:])
            with self.lock:
                self.model.apply_inputs(values)
        else:
            log.debug("unhandled RTDE command %d", cmd)

    # -- writing ---------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        """Send without ever blocking the emulator; drop data a stalled client cannot take."""
        with self.send_lock:
            if self.closed:
                return
            data = self.pending + data
            if len(data) > 1 << 20:  # the client stopped reading: drop, as a real controller does
                data = self.pending
            try:
                n = self.sock.send(data, socket.MSG_DONTWAIT)
            except BlockingIOError:
                n = 0
            except OSError:
                self.close()
                return
            self.pending = data[n:]

    def stream(self, now: float) -> None:
        """Called by the server loop each tick; sends a data package when due (under lock)."""
        if not self.started or self.output is None or now < self.next_send:
            return
        self.next_send = now + self.period_s
        m = self.model
        values = [m.output_value(n, now) for n in self.output.names]
        self._send_later = frame(CMD_DATA_PACKAGE, struct.pack(">B", 1) + self.output.pack(values))

    def flush(self) -> None:
        data = getattr(self, "_send_later", None)
        if data is not None:
            self._send_later = None
            self.send(data)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
