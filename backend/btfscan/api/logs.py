"""Logging for the server: uvicorn's configuration with API keys taken out of every logged line (a browser's
WebSocket carries its key in the query string, which the access log would otherwise keep). A parameter is
redacted by its decoded name, so `%6Bey=` or `KEY=` is redacted as `key=` is."""

from __future__ import annotations

import copy
import logging
import re
from typing import Any
from urllib.parse import unquote_plus

PARAMETER = re.compile(r"(?P<name>[^=&?;\s\"']+)=(?P<value>[^&;\s\"']*)")


def redact(text: str) -> str:
    """`text` with the value of every `key` parameter (by its decoded, case-folded name) replaced by ***."""

    def hide(m: re.Match[str]) -> str:
        if unquote_plus(m["name"]).strip().lower() == "key":
            return f"{m['name']}=***"
        return m[0]

    return PARAMETER.sub(hide, text) if "=" in text else text


class RedactKeys(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if record.args:
            args = record.args if isinstance(record.args, tuple) else (record.args,)
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in args)
        if isinstance(record.msg, str):
            record.msg = redact(record.msg)
        return True


def log_config() -> dict[str, Any]:
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_keys"] = {"()": RedactKeys}
    for handler in config["handlers"].values():
        handler.setdefault("filters", []).append("redact_keys")
    return config
