"""What the flight log hears besides the flight core: the autopilot's own log records (any thread)
and the STATUSTEXTs the commander hands the ground link, as ULog log strings ('L')."""

from __future__ import annotations

import logging

from atdm_sitl.autopilot.commands import StatusText
from atdm_sitl.ulog import LogLevel


def _level(levelno: int) -> LogLevel:
    if levelno >= logging.CRITICAL:
        return LogLevel.CRITICAL
    if levelno >= logging.ERROR:
        return LogLevel.ERROR
    if levelno >= logging.WARNING:
        return LogLevel.WARNING
    return LogLevel.INFO if levelno >= logging.INFO else LogLevel.DEBUG


class RecordTap(logging.Handler):
    """The autopilot's log records into the flight log's queue (any thread)."""

    def __init__(self, sink) -> None:
        super().__init__(logging.INFO)
        self._sink = sink

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._sink(_level(record.levelno), record.getMessage())
        except Exception:
            self.handleError(record)


class CommanderTap:
    """The commander as the ground link sees it: the same object, except that the STATUSTEXTs it
    hands over (events and command refusals) are also written to the flight log."""

    def __init__(self, commander, sink) -> None:
        self._commander = commander
        self._sink = sink

    def __getattr__(self, name: str):
        return getattr(self._commander, name)

    def drain_events(self):
        events = self._commander.drain_events()
        for event in events:
            if isinstance(event, StatusText):
                self._sink(LogLevel.from_mav_severity(event.severity), event.text)
        return events

    def handle_command(self, cmd):
        result = self._commander.handle_command(cmd)
        if result.text:
            self._sink(LogLevel.from_mav_severity(result.severity), result.text)
        return result
