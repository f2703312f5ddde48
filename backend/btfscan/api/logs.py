"""Logging for the server: uvicorn's configuration with API keys taken out of every logged line (a browser's
WebSocket carries its key in the query string, which the access log would otherwise keep)."""

from __future__ import annotations

import copy
import logging
import re
from typing import Any

KEY = re.compile(r"(key=)[^&\s\"']+", re.IGNORECASE)


class RedactKeys(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            args = record.args if isinstance(record.args, tuple) else (record.args,)
            record.args = tuple(KEY.sub(r"\1***", a) if isinstance(a, str) else a for a in args)
        if isinstance(record.msg, str):
            record.msg = KEY.sub(r"\1***", record.msg)
        return True


def log_config() -> dict[str, Any]:
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_keys"] = {"()": RedactKeys}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact_keys")
    return config
