"""The gripper's Modbus RTU link on fake time (``drivers.clock.FakeClock``), for the driver's
tests that own time: what ``ModbusGripperServer`` serves over a null modem, answered at once
from the same plant, as the replies of pymodbus's own response classes. It also models what an
RTU link does when a reply comes late: RTU frames carry no transaction id, and pymodbus's serial
client discards only what is already waiting when it sends (``ModbusSerialClient.send``), so a
reply still in flight then is read as the answer to the next request."""

from __future__ import annotations

from ..robotiq import COMMAND_REGISTER, STATUS_REGISTER, decode_command, encode_status
from .robotiq import KinematicGripper


class FakeModbusClient:
    """``client(port, baudrate, timeout)`` for ``RobotiqGripper(..., client=...)``: the plant's
    register map. ``late[function_code] = n``: the next n requests of that function (4: a status
    read, 16: a command write) get their reply late, still in flight when the next request is
    sent, which it then answers (a request with nothing else arriving times out); a reply that
    comes after its request was answered so waits and is discarded at the next send, as pymodbus
    discards what is waiting. ``requests`` keeps (time, function code) of each."""

    def __init__(self, plant: KinematicGripper, clock, slave_id: int = 9):
        self.plant, self.clock, self.slave_id = plant, clock, slave_id
        self.late: dict[int, int] = {}
        self.requests: list[tuple[float, int]] = []
        self._in_flight = None  # a late reply, arriving after the next request is sent
        self._waiting = None  # a reply that came after its request was answered by another
        self.discarded = 0  # replies discarded before a send (pymodbus logs each as a warning)
        self.socket = self  # the driver flushes ``client.socket``'s input on connect
        self.connected = False

    def __call__(self, port: str, baudrate: int, timeout_s: float) -> FakeModbusClient:
        return self

    def connect(self) -> bool:
        self.connected = True
        return True

    def reset_input_buffer(self) -> None:
        self._waiting = None

    def close(self) -> None:
        self.connected = False

    def _answer(self, function_code: int, reply):
        from pymodbus.exceptions import ModbusIOException

        self.requests.append((self.clock.monotonic(), function_code))
        if self._waiting is not None:  # pymodbus reads and drops what waits before it sends
            self._waiting, self.discarded = None, self.discarded + 1
        answer, self._in_flight = self._in_flight, None  # an earlier late reply arrives now
        late = bool(self.late.get(function_code))
        if late:
            self.late[function_code] -= 1
            self._in_flight = reply
        elif answer is not None:
            self._waiting = reply  # this request's own reply comes after the stale one was read
        if answer is None:
            if late:
                raise ModbusIOException("No response received after 0 retries")
            return reply
        return answer

    def read_input_registers(self, address: int, *, count: int, device_id: int):
        from pymodbus.pdu.register_message import ReadInputRegistersResponse

        if (address, count, device_id) != (STATUS_REGISTER, 3, self.slave_id):
            raise ValueError(f"fake gripper link: no status read at {address:#06x} x {count} on slave {device_id}")
        return self._answer(4, ReadInputRegistersResponse(registers=encode_status(self.plant.status())))

    def write_registers(self, address: int, values, *, device_id: int):
        from pymodbus.pdu.register_message import WriteMultipleRegistersResponse

        if (address, len(values), device_id) != (COMMAND_REGISTER, 3, self.slave_id):
            raise ValueError(f"fake gripper link: no command write at {address:#06x} x {len(values)} on slave {device_id}")
        self.plant.command(decode_command(list(values)))
        return self._answer(16, WriteMultipleRegistersResponse(address=address, count=len(values)))
