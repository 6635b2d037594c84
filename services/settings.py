"""Settings shared by every service process: pydantic-settings, read from `HIERMAP_*` env and CLI.

Precedence: defaults < environment (`HIERMAP_VEHICLE=ugv2`, `HIERMAP_CONNECT=tcp/10.0.0.5:7447`,
`ZENOH_CONFIG=/etc/zenoh/client.json5`) < command-line options. A service's own settings subclass
`ServiceSettings` and add their fields (same env prefix).
"""

from __future__ import annotations

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from hiermap.errors import ConfigError
from services.session import DEFAULT_ENDPOINT

NAME_HELP = "letters, digits, '_' or '-' (a single key chunk)"


class ServiceSettings(BaseSettings):
    """Common settings: where the network is, which vehicle, queue and history bounds."""

    model_config = SettingsConfigDict(env_prefix="HIERMAP_", extra="forbid")

    prefix: str = Field("hiermap", description="Root key chunk of every key.")
    vehicle: str = Field("ugv1", description="Vehicle name: the second key chunk.")
    connect: str = Field(DEFAULT_ENDPOINT, description="Router endpoint (client mode).")
    zenoh_config: str | None = Field(None, description="JSON5 zenoh config file (else $ZENOH_CONFIG).")
    pipeline_config: str | None = Field(None, description="PipelineConfig file (YAML/JSON) for the stages.")
    queue_size: int = Field(4096, ge=16, description="Bounded inbox: a full inbox back-pressures zenoh.")
    history_max: int = Field(500_000, ge=1, description="Outputs kept per key for catch-up/late joiners.")
    diag_period_s: float = Field(0.5, gt=0, description="Diag publication period.")
    catchup_timeout_s: float = Field(120.0, gt=0, description="Deadline of one history query.")
    parent_pid: int | None = Field(None, description="Stop when this process is gone (set by `hiermap up`).")
    nice: int | None = Field(None, ge=0, le=19, description="CPU niceness (default: 5 off the frame path).")
    batch_s: float | None = Field(
        None,
        ge=0,
        le=1,
        description="After a wake-up, wait this long before draining the inbox, so one wake-up takes a "
        "batch (default: 0.1 s for recorder and lcai, off the frame path; 0 elsewhere).",
    )

    batch_max: int = Field(
        64,
        ge=1,
        le=64,
        description="Publish the outputs of up to this many seqs processed in one go as one batch "
        "sample per key (schemas/batch.py; a single message always travels plain); 1: no batches.",
    )

    @field_validator("prefix", "vehicle")
    @classmethod
    def _chunk(cls, value: str) -> str:
        if not is_key_chunk(value):
            raise ValueError(f"{value!r} is not a key chunk ({NAME_HELP})")
        return value


def is_key_chunk(value: str) -> bool:
    """A name that is one key chunk: a vehicle, a prefix (non-empty; letters, digits, '_', '-')."""
    return bool(value) and all(c.isalnum() or c in "_-" for c in value)


def load_settings(cls: type[ServiceSettings], **overrides: object) -> ServiceSettings:
    """Build settings from env + the CLI options that were given (None means "not given")."""
    given = {k: v for k, v in overrides.items() if v is not None}
    try:
        return cls(**given)
    except Exception as exc:  # pydantic ValidationError: name the field and the value
        errors = getattr(exc, "errors", None)
        if errors:
            first = errors()[0]
            loc = ".".join(str(p) for p in first["loc"])
            where = f"env HIERMAP_{loc.upper()}"  # a field the command line has no option for: env only
            if loc in overrides:
                where = f"CLI --{loc.replace('_', '-')} or {where}"
            raise ConfigError(f"setting {loc}={first.get('input')!r}: {first['msg']} ({where})") from None
        raise ConfigError(str(exc)) from None
