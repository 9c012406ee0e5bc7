"""``ConfigError``, in a module of its own: every layer raises it (the rules, the registry, the domains, the API)
and none of them needs the config machinery (OmegaConf, Hydra) to do so."""

from __future__ import annotations

from typing import Any


class ConfigError(ValueError):
    """A user-settable value breaks a rule: names the key, the value and what is allowed."""

    def __init__(self, key: str, value: Any, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"invalid config: {key}={value!r}: {allowed}")
