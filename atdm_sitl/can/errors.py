"""CAN-layer errors, rooted in :mod:`atdm_sitl.errors` and, where python-can callers expect it, in
python-can's own tree, so ``except can.CanError`` and ``except atdm_sitl.errors.AtdmError`` both work.
"""

from __future__ import annotations

import can

from atdm_sitl.errors import DeadlineError, DeviceError, LinkError, ProtocolError


class InvalidFrameError(ProtocolError, can.CanOperationError):
    """A frame a CAN 2.0A controller cannot put on the wire (DLC > 8, 29-bit or > 11-bit ID, FD)."""


class CanBusError(LinkError, can.CanOperationError):
    """The simulated controller refused a transmission (bus-off, TX buffer full)."""


class BusOffError(CanBusError):
    """The node's transmit error counter passed 255: it takes no part in bus traffic until recovery."""


class TxBufferFullError(CanBusError):
    """The node's transmit queue is full (the bus is overloaded or the node is error-passive)."""


class ReplyTimeoutError(DeadlineError):
    """A device did not answer a request within its deadline, after every retry."""


class AlarmError(DeviceError):
    """A device reported an alarm / hardware error; ``alarms`` names the bits."""

    def __init__(self, message: str, alarms: object = None) -> None:
        super().__init__(message)
        self.alarms = alarms


class CommandRejectedError(DeviceError):
    """A device acknowledged a write with "fail" (INNFOS ``[cmd, 0]``, Dynamixel status error)."""
