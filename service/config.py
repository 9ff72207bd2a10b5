"""Service settings: pydantic-settings with the ``RIDGEVALLEY_`` prefix, nothing read at import.

Every field can be set as an environment variable ``RIDGEVALLEY_<NAME>`` (complex ones as
JSON, e.g. ``RIDGEVALLEY_TOKENS='{"ops": "…"}'``), from a TOML file given to
:meth:`Settings.from_toml` (``ridgevalley serve --config``), or as constructor arguments
(tests). Planner tuning never comes from here: it is part of each request.
"""

from __future__ import annotations

import hmac
import ipaddress
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    SecretStr,
    ValidationError,
    field_validator,
    model_validator,
)
from pydantic_settings import BaseSettings, SettingsConfigDict

from mavlink import PROFILES
from mavlink.transfer import TransferSettings

AuthMode = Literal["token", "open"]

_CONNECTION_SCHEMES = ("udpin", "udpout", "tcp")


class VehicleConfig(BaseModel):
    """One vehicle the operator lets clients upload missions to.

    Clients name a vehicle; only the operator's configuration says where it is, so a
    client can never make the server open an address of its choosing.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    connection: str = Field(
        description="MAVLink connection: udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"
    )
    profile: str = Field(description="vehicle profile name (see mavlink.PROFILES)")
    description: str = ""
    # The mission protocol's timers (mavlink.transfer.TransferSettings): its defaults are
    # the spec's, and the floor of each step's budget; retry timers adapt to the link.
    timeout_s: float = Field(default=1.5, gt=0, le=60, description="reply timeout (s)")
    item_timeout_s: float = Field(default=0.25, gt=0, le=10, description="item timeout (s)")
    retries: int = Field(default=5, ge=0, le=50, description="retries per step, per item")
    restarts: int = Field(
        default=5, ge=0, le=20, description="times an abandoned transfer is begun again"
    )
    lookahead: bool = Field(
        default=True, description="offer the next items when a request is late (false: only "
        "when asked)",
    )  # fmt: skip

    def transfer_settings(self) -> TransferSettings:
        """Return the transfer settings of uploads to this vehicle."""
        return TransferSettings(
            timeout_s=self.timeout_s, item_timeout_s=self.item_timeout_s,
            retries=self.retries, restarts=self.restarts, lookahead=self.lookahead,
        )  # fmt: skip

    @field_validator("connection")
    @classmethod
    def _known_scheme(cls, value: str) -> str:
        scheme, _, rest = value.partition(":")
        host, _, port = rest.rpartition(":")
        if scheme not in _CONNECTION_SCHEMES or not host or not port.isdigit():
            raise ValueError(
                f"bad connection {value!r}; use udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT"
            )
        return value

    @field_validator("profile")
    @classmethod
    def _known_profile(cls, value: str) -> str:
        if value not in PROFILES:
            raise ValueError(
                f"unknown vehicle profile {value!r}; choose one of {', '.join(PROFILES)}"
            )
        return value


def is_loopback(host: str) -> bool:
    """Return True if `host` names only this machine (127.0.0.0/8, ::1 or ``localhost``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Settings(BaseSettings):
    """Service settings; each field can be set as ``RIDGEVALLEY_<NAME>``.

    Authentication: with ``tokens`` set, every ``/v1`` request except ``/v1/health`` needs
    ``Authorization: Bearer <token>``. Without tokens the service runs in *open
    development mode*, which is only allowed when ``host`` is a loopback address, and
    then also refuses requests from other addresses.
    """

    model_config = SettingsConfigDict(env_prefix="RIDGEVALLEY_", extra="forbid")

    database_path: Path = Field(
        default=Path("var/ridgevalley.sqlite3"), description="the SQLite database file"
    )
    host: str = Field(default="127.0.0.1", description="address to listen on")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port")
    workers: int = Field(default=2, ge=1, le=64, description="planning worker processes")
    decode_workers: int = Field(
        default=1, ge=1, le=16, description="worker processes that decode uploads and hillshades"
    )
    decode_timeout_s: float = Field(
        default=60.0, gt=0, description="wall time to decode one upload or hillshade"
    )

    tokens: dict[str, SecretStr] = Field(
        default_factory=dict, description="operator name -> bearer token (16 characters or more)"
    )
    vehicles: dict[str, VehicleConfig] = Field(
        default_factory=dict,
        description=(
            "vehicle name -> {connection, profile, description, timeout_s, item_timeout_s, "
            "retries, restarts, lookahead} that uploads go to"
        ),
    )

    plan_timeout_s: float = Field(default=120.0, gt=0, description="wall time per plan attempt")
    plan_memory_mb: int = Field(
        default=4096,
        ge=256,
        description="resident-memory limit of a worker during one plan (watched on Linux, "
        "the worker killed past it; elsewhere an address-space limit)",
    )
    max_attempts: int = Field(
        default=3, ge=1, le=20, description="tries of a plan whose worker process died"
    )
    hard_kill_grace_s: float = Field(
        default=10.0, gt=0, description="after the time limit, how long a worker may take to stop"
    )
    max_body_bytes: int = Field(
        default=64 * 1024 * 1024, gt=0, description="largest request body (a DEM upload)"
    )
    max_queued_plans: int = Field(
        default=200, ge=1, description="plans queued or running at once; more get 429"
    )
    max_queued_per_operator: int = Field(
        default=50, ge=1, description="plans one token may have queued or running at once"
    )
    max_json_bytes: int = Field(
        default=1024 * 1024,
        gt=0,
        description="largest request body but a tile upload (a plan is a few KB)",
    )
    max_dem_cells: int = Field(
        default=4_000_000, gt=0, description="largest raster (cells) or mesh (vertices) accepted"
    )
    cache_max_bytes: int = Field(
        default=2 * 1024**3, ge=0, description="stage cache size; least recently used go first"
    )
    worker_models: int = Field(
        default=2, ge=0, le=16, description="prepared tiles each worker keeps in memory"
    )
    warm_workers: bool = Field(
        default=True,
        description="once a plan on a tile is done, load its model into the idle workers "
        "with room for it",
    )
    busy_timeout_s: float = Field(default=30.0, gt=0, description="SQLite busy timeout")
    poll_interval_s: float = Field(default=0.5, gt=0, description="job queue poll interval")

    # Planning on a Dask cluster (service/work/dask.py); unset, the local processes plan.
    dask_scheduler: str | None = Field(
        default=None,
        description="Dask scheduler (tcp://HOST:PORT, tls://HOST:PORT) that plans, feature "
        "lines and re-plans run on; null: this machine's worker processes",
    )
    dask_tls_ca_file: Path | None = Field(
        default=None, description="CA certificate (PEM) the scheduler's certificate must chain to"
    )
    dask_tls_cert_file: Path | None = Field(
        default=None, description="this service's client certificate (PEM) for a tls:// scheduler"
    )
    dask_tls_key_file: Path | None = Field(
        default=None, description="the private key (PEM) of dask_tls_cert_file"
    )
    dask_allow_plaintext: bool = Field(
        default=False,
        description="allow a tcp:// scheduler outside loopback (tiles and plans then cross the "
        "network unencrypted and unauthenticated)",
    )
    dask_fallback_local: bool = Field(
        default=False,
        description="while the Dask scheduler is unreachable, plan on this machine's worker "
        "processes instead of keeping plans queued",
    )
    dask_connect_timeout_s: float = Field(
        default=10.0, gt=0, description="how long one connection attempt to the scheduler may take"
    )
    dask_tiles_held: int = Field(
        default=4, ge=1, le=64,
        description="tiles (bytes and cached stages) kept on the Dask workers between plans",
    )  # fmt: skip

    # Re-planning standing missions on new terrain (service/replan/).
    terrain_inbox: Path | None = Field(
        default=None,
        description="folder the re-plan job takes new DEM files from (write a file as NAME.part "
        "and rename it, so a half-written file is never read); null: no inbox",
    )
    replan_interval_s: float | None = Field(
        default=None,
        gt=0,
        description="`serve` runs the re-plan job this often; null: never (use cron/systemd "
        "with `ridgevalley replan --once`)",
    )
    replan_lock_lease_s: float = Field(
        default=120.0, ge=5, description="lease of the re-plan lock; the runner renews it"
    )
    replan_timeout_s: float = Field(
        default=3600.0, gt=0, description="longest a re-plan run waits for its plans"
    )
    replan_change_tolerance_m: float = Field(
        default=1.0, ge=0, description="a revision whose path moved less than this is unchanged"
    )
    replan_corridor_buffer_m: float = Field(
        default=0.0, ge=0, description="margin around a mission's path when matching new terrain"
    )
    replan_webhook_url: str | None = Field(
        default=None,
        description="operator's URL that each re-plan run's new revisions are POSTed to as JSON",
    )
    replan_webhook_timeout_s: float = Field(
        default=10.0, gt=0, description="how long a webhook POST may take"
    )

    @field_validator("tokens")
    @classmethod
    def _strong_tokens(cls, value: dict[str, SecretStr]) -> dict[str, SecretStr]:
        for name, token in value.items():
            if len(token.get_secret_value()) < 16:
                raise ValueError(f"token of {name!r} is shorter than 16 characters")
        return value

    @field_validator("replan_webhook_url")
    @classmethod
    def _http_url(cls, value: str | None) -> str | None:
        if value is not None and not value.startswith(("http://", "https://")):
            raise ValueError(f"webhook URL must be http:// or https://, got {value!r}")
        return value

    @model_validator(mode="after")
    def _open_only_on_loopback(self) -> Settings:
        if not self.tokens and not is_loopback(self.host):
            raise ValueError(
                f"no tokens configured: open development mode is only allowed on 127.0.0.1, "
                f"not on {self.host!r}; set RIDGEVALLEY_TOKENS to serve other hosts"
            )
        return self

    @model_validator(mode="after")
    def _dask_secure(self) -> Settings:
        tls = (self.dask_tls_ca_file, self.dask_tls_cert_file, self.dask_tls_key_file)
        if self.dask_scheduler is None:
            if any(f is not None for f in tls):
                raise ValueError("dask_tls_* files are set but dask_scheduler is not")
            return self
        scheme, sep, rest = self.dask_scheduler.partition("://")
        host, _, port = rest.rpartition(":")
        if not sep or scheme not in ("tcp", "tls") or not host or not port.isdigit():
            raise ValueError(
                f"bad dask_scheduler {self.dask_scheduler!r}; use tcp://HOST:PORT or "
                "tls://HOST:PORT"
            )
        if scheme == "tls" and any(f is None for f in tls):
            raise ValueError(
                "a tls:// Dask scheduler needs dask_tls_ca_file, dask_tls_cert_file and "
                "dask_tls_key_file"
            )
        missing = [str(f) for f in tls if f is not None and not Path(f).is_file()]
        if missing:
            raise ValueError(f"dask_tls_* file(s) not found: {', '.join(missing)}")
        if scheme == "tcp" and any(f is not None for f in tls):
            raise ValueError("dask_tls_* files are set but dask_scheduler is tcp://; use tls://")
        if scheme == "tcp" and not is_loopback(host) and not self.dask_allow_plaintext:
            raise ValueError(
                f"refusing plain-TCP Dask scheduler {self.dask_scheduler!r} outside loopback: "
                "use tls:// with dask_tls_* files, or set dask_allow_plaintext to accept an "
                "unencrypted, unauthenticated link"
            )
        return self

    def operator_for(self, token: str) -> str | None:
        """Return the operator whose bearer token `token` is (None: no one's).

        Every configured token is compared in constant time, so the time taken says
        nothing about which one (or whether any) matched.
        """
        presented = token.encode()
        match = None
        for name, secret in self.tokens.items():
            if hmac.compare_digest(presented, secret.get_secret_value().encode()):
                match = name
        return match

    @property
    def auth_mode(self) -> AuthMode:
        """``"token"`` when operator tokens are configured, else ``"open"`` (dev mode)."""
        return "token" if self.tokens else "open"

    @classmethod
    def from_toml(cls, path: Path, **overrides: Any) -> Settings:
        """Read settings from a TOML file; `overrides` (e.g. CLI options) win over it.

        Environment variables still fill the fields the file and the overrides leave out.
        """
        with path.open("rb") as fp:
            data = tomllib.load(fp)
        data.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**data)


def settings_help() -> str:
    """Return every setting with its variable, TOML key, default and meaning (for --help).

    Generated from :class:`Settings`, so the help cannot drift from the code.
    """
    lines = [
        "settings (environment variable, or key of the --config TOML file; "
        "command-line options win over the file, the file over the environment):"
    ]
    for name, info in Settings.model_fields.items():
        default = info.get_default(call_default_factory=True)
        shown = "none" if default in (None, {}, []) else repr(default)
        if isinstance(default, Path):
            shown = str(default)
        lines.append(f"  {name} = {shown}   [RIDGEVALLEY_{name.upper()}]")
        lines.append(f"      {info.description or ''}".rstrip())
    lines.append("example TOML: see the README's 'The service' section")
    return "\n".join(lines)


EXAMPLE_TOML = """\
# ridgevalley serve --config ops.toml
host = "0.0.0.0"
port = 8000
workers = 2
database_path = "var/ridgevalley.sqlite3"
plan_timeout_s = 120.0
max_dem_cells = 4000000
terrain_inbox = "var/inbox"
replan_interval_s = 3600.0

[tokens]
ops = "change-me-to-a-long-random-token"

[vehicles.uav1]
connection = "udpout:10.0.0.5:14550"
profile = "ardupilot-copter"
description = "survey copter"
restarts = 5         # begin an abandoned transfer again up to 5 times
"""
"""An operator's settings file: tokens, a vehicle, limits, re-planning (in the README too)."""


class SettingsError(Exception):
    """Settings that cannot be used (bad values, unreadable file); ``code`` is stable."""

    code = "invalid_config"


def load_settings(config: Path | None, **overrides: Any) -> Settings:
    """Return settings from the environment, an optional TOML file, and CLI `overrides`.

    Overrides that are None are ignored (the option was not given); the rest win over
    the file, which wins over the environment.

    Raises
    ------
    SettingsError
        Naming every bad field, or the file that cannot be read.
    """
    given = {k: v for k, v in overrides.items() if v is not None}
    try:
        if config is not None:
            return Settings.from_toml(config, **given)
        return Settings(**given)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in exc.errors()
        )
        raise SettingsError(problems) from None
    except OSError as exc:
        raise SettingsError(f"cannot read {config}: {exc.strerror}") from None


@lru_cache
def get_settings() -> Settings:
    """Return the settings from the environment (built once, on first use)."""
    return Settings()
