"""The RTDE protocol (version 2) as a UR controller serves it on TCP 30004: framing, the
controller's variable table and its data types, and how a recipe's values are packed.

Written from Universal Robots' RTDE guide (the package layout, the type names, the replies
NOT_FOUND and IN_USE) and checked against two clients: ur_rtde's C++ client (``src/rtde.cpp``)
and UR's own Python client. Every number is big-endian. A package is ``uint16 size`` (header
included), ``uint8 type``, then its payload.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

HEADER = struct.Struct(">HB")
PROTOCOL_VERSION = 2

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")
KNOWN_TYPES = {REQUEST_PROTOCOL_VERSION, GET_URCONTROL_VERSION, TEXT_MESSAGE, DATA_PACKAGE, SETUP_OUTPUTS,
               SETUP_INPUTS, START, PAUSE}

# Text message levels (protocol 2).
EXCEPTION, ERROR, WARNING, INFO = 0, 1, 2, 3

FORMATS = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
           "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}


class ProtocolError(ValueError):
    """A package that no controller would accept (too short, a size that lies, an unknown type)."""


def _table() -> tuple[dict[str, str], dict[str, str]]:
    """The CB3 (PolyScope 3.15) variables: outputs the controller sends and inputs it takes."""
    out = {"timestamp": "DOUBLE", "actual_execution_time": "DOUBLE", "robot_mode": "INT32", "safety_mode": "INT32",
           "safety_status": "INT32", "joint_mode": "VECTOR6INT32", "runtime_state": "UINT32",
           "robot_status_bits": "UINT32", "safety_status_bits": "UINT32", "actual_digital_input_bits": "UINT64",
           "actual_digital_output_bits": "UINT64", "analog_io_types": "UINT32", "io_current": "DOUBLE",
           "tool_mode": "UINT32", "tool_analog_input_types": "UINT32", "tool_output_voltage": "INT32",
           "tool_output_current": "DOUBLE", "tool_temperature": "DOUBLE", "tcp_force_scalar": "DOUBLE",
           "speed_scaling": "DOUBLE", "target_speed_fraction": "DOUBLE", "actual_momentum": "DOUBLE",
           "actual_main_voltage": "DOUBLE", "actual_robot_voltage": "DOUBLE", "actual_robot_current": "DOUBLE",
           "actual_tool_accelerometer": "VECTOR3D", "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
           "payload": "DOUBLE", "payload_cog": "VECTOR3D", "payload_inertia": "VECTOR6D",
           "script_control_line": "UINT32", "output_bit_registers0_to_31": "UINT32",
           "output_bit_registers32_to_63": "UINT32", "input_bit_registers0_to_31": "UINT32",
           "input_bit_registers32_to_63": "UINT32"}
    for name in ("target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q", "actual_qd",
                 "actual_current", "joint_control_output", "actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force",
                 "target_TCP_pose", "target_TCP_speed", "joint_temperatures", "actual_joint_voltage"):
        out[name] = "VECTOR6D"
    for k in range(2):
        out[f"standard_analog_input{k}"] = out[f"standard_analog_output{k}"] = "DOUBLE"
        out[f"tool_analog_input{k}"] = "DOUBLE"
    inp = {"speed_slider_mask": "UINT32", "speed_slider_fraction": "DOUBLE", "standard_analog_output_mask": "UINT8",
           "standard_analog_output_type": "UINT8", "standard_analog_output_0": "DOUBLE",
           "standard_analog_output_1": "DOUBLE", "external_force_torque": "VECTOR6D",
           "input_bit_registers0_to_31": "UINT32", "input_bit_registers32_to_63": "UINT32"}
    for name in ("standard_digital_output", "configurable_digital_output", "tool_digital_output"):
        inp[name] = inp[f"{name}_mask"] = "UINT8"
    for k in range(48):
        for side, table in (("input", inp), ("output", out)):
            table[f"{side}_int_register_{k}"] = "INT32"
            table[f"{side}_double_register_{k}"] = "DOUBLE"
        out[f"input_int_register_{k}"], out[f"input_double_register_{k}"] = "INT32", "DOUBLE"
    for k in range(64, 128):
        inp[f"input_bit_register_{k}"] = out[f"input_bit_register_{k}"] = out[f"output_bit_register_{k}"] = "BOOL"
    return out, inp


OUTPUTS, INPUTS = _table()


def encode(kind: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), kind) + payload


@dataclass(frozen=True)
class Package:
    kind: int
    payload: bytes


class Framer:
    """Splits a byte stream into packages; a size below the header's or an unknown type is a
    ``ProtocolError`` (a real controller drops such a client)."""

    def __init__(self):
        self._buf = bytearray()

    def feed(self, data: bytes) -> list[Package]:
        self._buf += data
        out = []
        while len(self._buf) >= HEADER.size:
            size, kind = HEADER.unpack_from(self._buf)
            if size < HEADER.size:
                raise ProtocolError(f"RTDE package size {size} is below the header's {HEADER.size}")
            if kind not in KNOWN_TYPES:
                raise ProtocolError(f"RTDE package type {kind} ({chr(kind)!r}) is not one of the protocol's")
            if len(self._buf) < size:
                break
            out.append(Package(kind, bytes(self._buf[HEADER.size:size])))
            del self._buf[:size]
        return out


def recipe_struct(types: list[str]) -> struct.Struct:
    return struct.Struct(">" + "".join(FORMATS[t] for t in types))


def data_package_writer(recipe_id: int, types: list[str]):
    """A function from a recipe's values (vectors as sequences) to its data package, its layout
    set up once: an emulator writes each client's recipe 125 times a second."""
    layout = recipe_struct(types)
    head = HEADER.pack(HEADER.size + 1 + layout.size, DATA_PACKAGE) + bytes([recipe_id])
    vector = [FORMATS[t][0].isdigit() for t in types]

    def write(values) -> bytes:
        flat = []
        for v, is_vector in zip(values, vector, strict=True):
            if is_vector:
                flat.extend(v)
            else:
                flat.append(v)
        return head + layout.pack(*flat)

    return write


def unpack_values(types: list[str], data: bytes) -> list:
    """Values of one recipe from a data package's payload (after the recipe id byte)."""
    s = recipe_struct(types)
    if len(data) != s.size:
        raise ProtocolError(f"RTDE data package holds {len(data)} bytes, its recipe {len(types)} variables "
                            f"({s.size} bytes)")
    flat, out, i = s.unpack(data), [], 0
    for t in types:
        n = int(FORMATS[t][0]) if FORMATS[t][0].isdigit() else 1
        out.append(list(flat[i:i + n]) if n > 1 else flat[i])
        i += n
    return out


def parse_names(payload: bytes) -> list[str]:
    """A setup's comma-separated names (ur_rtde ends the list with a comma, UR's client does not)."""
    text = payload.decode("ascii", errors="replace")
    return [n.strip() for n in text.split(",") if n.strip()]


def text_message(message: str, source: str = "dagrd-emulator", level: int = INFO) -> bytes:
    m, s = message.encode()[:255], source.encode()[:255]
    return encode(TEXT_MESSAGE, bytes([len(m)]) + m + bytes([len(s)]) + s + bytes([level]))

