"""The one exception hierarchy of atdm-sitl.

Every error the library raises on purpose derives from :class:`AtdmError`, so a caller (the CLI above
all) can tell "the user gave us something wrong" (:class:`UsageError` and its children, exit code 2)
from a bug. Library code never exits the process; the CLI maps these to exit codes.
"""

from __future__ import annotations


class AtdmError(Exception):
    """Root of every error atdm-sitl raises deliberately."""


class UsageError(AtdmError):
    """Bad input from the user: a file, a value or a port. The CLI reports it and exits with code 2."""


class MissingExtraError(UsageError):
    """A feature needs an optional dependency group (a pyproject extra) that is not installed.

    The message names the feature, the missing module and the install command, e.g.
    ``atdm-sitl review needs the 'record' extra (module 'rerun' is not installed): ...``.
    """

    def __init__(self, extra: str, module: str, needed_for: str) -> None:
        self.extra = extra
        self.module = module
        super().__init__(
            f"{needed_for} needs the '{extra}' extra (module '{module}' is not installed): "
            f"pip install 'atdm-sitl[{extra}]' (in a source checkout: pip install -e '.[{extra}]')"
        )


class VehicleConfigError(UsageError):
    """A vehicle parameter file is unreadable or invalid.

    The message always names the file, the dotted key and the problem, e.g.
    ``vehicle.toml: uav.mass_kg: must be > 0, got -1``.
    """

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {problem}")


class CampaignFileError(VehicleConfigError):
    """A campaign file is unreadable or invalid; the message names the file, the dotted key and the
    problem, in the vehicle file's words (``wc.toml: design.values.seed: must be a non-empty array``)."""


class ModelError(AtdmError):
    """The MuJoCo model could not be built or a name in it could not be resolved."""


class ProtocolError(AtdmError):
    """Bytes that do not decode under the protocol they claim (MAVLink, INNFOS CAN, Dynamixel)."""


class LinkError(AtdmError):
    """A transport failed: a port in use, a peer lost, a deadline missed."""


class DeadlineError(LinkError):
    """A blocking wait reached its deadline."""


class PortInUseError(LinkError, UsageError):
    """A listening port is already taken (a user-facing problem: exit code 2)."""


class DeviceError(AtdmError):
    """An actuator or its bus reported a fault (alarm, bus-off, refused command)."""


class LimitError(DeviceError, UsageError):
    """A command was refused because it exceeds a limit (e.g. cable working tension). Never clipped."""
