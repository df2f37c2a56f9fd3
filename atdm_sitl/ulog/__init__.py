"""PX4 ULog: the file format (:mod:`.format`, pure encoders returning bytes) and a buffered file
writer (:mod:`.writer`). Knows nothing of the autopilot; what it logs is the caller's."""

from atdm_sitl.ulog.format import DataEncoder, Field, LogLevel, MessageFormat
from atdm_sitl.ulog.writer import ULogWriter

__all__ = ["DataEncoder", "Field", "LogLevel", "MessageFormat", "ULogWriter"]
