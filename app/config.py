"""Settings: the only place that reads the environment."""

from __future__ import annotations

import hmac
import json
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

PROJECT_ROOT = Path(__file__).resolve().parent.parent
"""The checkout: migrations, templates and static files live beside the packages."""

MIN_SECRET_LENGTH = 32


class Settings(BaseSettings):
    """hcbench configuration, read from ``HCBENCH_*`` environment variables (or ``.env``)."""

    model_config = SettingsConfigDict(
        env_prefix="HCBENCH_", env_file=".env", extra="ignore", env_nested_delimiter="__"
    )

    environment: Literal["development", "test", "production"] = "development"
    data_dir: Path = Field(default=PROJECT_ROOT / "var", description="SQLite file, secret key")
    database_url: str = Field(
        default="", description="SQLAlchemy URL; empty means SQLite at DATA_DIR/hcbench.sqlite3"
    )
    secret_key: str = Field(default="", description="signs cookies; generated in development")
    host: str = "127.0.0.1"
    port: int = 8000
    public_url: str = Field(
        default="", description="URL shown to tablets; default http://HOST:PORT"
    )
    session_max_age_s: int = 12 * 3600
    cookie_secure: bool = Field(default=False, description="set True behind HTTPS")
    trusted_proxies: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="reverse proxies (addresses or networks) whose X-Forwarded-For is believed",
    )
    log_level: str = "info"
    max_body_bytes: int = Field(default=2_000_000, description="largest request body accepted")
    max_bundle_bytes: int = Field(default=500_000_000, description="largest bundle import")
    max_rosbag_bytes: int = Field(
        default=500_000_000, description="largest ROS bag upload (POST /api/trials/{id}/rosbag)"
    )
    max_concurrent_uploads: int = Field(
        default=2, ge=1, description="bundle uploads read at once; more are answered 429"
    )
    http_header_timeout_s: float = Field(
        default=10.0, gt=0, description="a connection's request line and headers must arrive within"
    )
    http_body_idle_s: float = Field(
        default=30.0, gt=0, description="longest silence while a request body is being read"
    )
    http_keep_alive_s: int = Field(
        default=5, ge=1, description="an idle keep-alive connection is closed after"
    )
    warm_results_views: int = Field(
        default=4,
        ge=0,
        description="results pages `hcbench serve` computes as it starts (the studies changed "
        "last); 0 computes each on its first view",
    )

    zenoh_enabled: bool = True
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    zenoh_listen: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"]
    )
    zenoh_connect: Annotated[list[str], NoDecode] = Field(default_factory=list)
    zenoh_prefix: str = Field(default="hcbench", pattern=r"^[A-Za-z0-9_-]+(/[A-Za-z0-9_-]+)*$")
    zenoh_retry_max_s: float = Field(
        default=30.0, gt=0, description="longest wait between attempts to open the Zenoh session"
    )
    zenoh_username: str = Field(
        default="", description="Zenoh user-password authentication: the server's user"
    )
    zenoh_password: str = Field(default="", description="the password of HCBENCH_ZENOH_USERNAME")
    zenoh_tls_ca: str = Field(default="", description="CA file that signs the router's certificate")
    zenoh_tls_cert: str = Field(default="", description="the server's own TLS certificate file")
    zenoh_tls_key: str = Field(default="", description="the private key of HCBENCH_ZENOH_TLS_CERT")
    zenoh_tls_mtls: bool = Field(
        default=False, description="mutual TLS: show the certificate when connecting"
    )
    robot_offline_after_s: float = Field(
        default=10.0,
        gt=0,
        description="a robot without a liveliness token silent for longer is shown offline",
    )
    robot_telemetry_event_hz: float = Field(
        default=5.0, ge=0, description="live telemetry events per robot and second; 0: all"
    )
    robot_summary_max_bytes: int = Field(default=4 * 1024 * 1024, ge=1024)
    robot_queue_max_bytes: int = Field(
        default=16 * 1024 * 1024,
        ge=1024,
        description="payload bytes one robot's messages may hold in the writer's queue; more "
        "are dropped unacked (the robot resends), other robots are unaffected",
    )
    robot_shed_telemetry_above: int = Field(
        default=1000,
        ge=1,
        description="robot messages waiting for the database above which telemetry is shed",
    )
    dead_letter_max_rows: int = Field(
        default=10_000, ge=1, description="dead letters kept; the oldest beyond are deleted"
    )
    dead_letter_max_bytes: int = Field(
        default=50 * 1024 * 1024,
        ge=64 * 1024,
        description="stored bytes of refused payloads kept; the oldest letters beyond are deleted",
    )
    dead_letter_retention_days: float = Field(
        default=30.0, gt=0, description="dead letters older than this are deleted"
    )
    dead_letters_per_minute: float = Field(
        default=60.0,
        ge=1,
        description="dead letters per minute for each registered robot, and for all the robot "
        "ids nobody registered together",
    )
    event_key: str = Field(
        default="",
        description="signs live events between instances; default derived from SECRET_KEY",
    )
    event_max_bytes: int = Field(
        default=64 * 1024, ge=1024, description="larger live events from the bus are dropped"
    )

    @field_validator("zenoh_listen", "zenoh_connect", mode="before")
    @classmethod
    def _split_endpoints(cls, value: object) -> object:
        # Accept "tcp/127.0.0.1:7447,tcp/127.0.0.1:7448" as well as a JSON list.
        if isinstance(value, str):
            if value.strip().startswith("["):
                return json.loads(value)
            return [part.strip() for part in value.split(",") if part.strip()]
        return value

    @field_validator("trusted_proxies", mode="before")
    @classmethod
    def _split_proxies(cls, value: object) -> object:
        # "127.0.0.1,10.0.0.0/8"; each must parse, or a typo would silently trust nobody.
        if isinstance(value, str):
            value = [part.strip() for part in value.split(",") if part.strip()]
        if isinstance(value, list):
            from app.services.throttle import parse_networks

            try:
                parse_networks(str(entry) for entry in value)
            except ValueError as exc:
                raise ValueError(f"HCBENCH_TRUSTED_PROXIES: {exc}") from exc
        return value

    @model_validator(mode="after")
    def _refuse_default_secret_outside_development(self) -> Settings:
        if self.environment == "production" and len(self.secret_key) < MIN_SECRET_LENGTH:
            raise ValueError(
                "HCBENCH_SECRET_KEY must be set to a random string of at least "
                f"{MIN_SECRET_LENGTH} characters in production "
                "(e.g. python -c 'import secrets; print(secrets.token_urlsafe(48))')"
            )
        return self

    @model_validator(mode="after")
    def _zenoh_credentials_are_complete(self) -> Settings:
        if bool(self.zenoh_username) != bool(self.zenoh_password):
            raise ValueError(
                "HCBENCH_ZENOH_USERNAME and HCBENCH_ZENOH_PASSWORD go together: set both (the "
                "server's user and password from `hcbench zenoh-router-config`) or neither"
            )
        if bool(self.zenoh_tls_cert) != bool(self.zenoh_tls_key):
            raise ValueError("HCBENCH_ZENOH_TLS_CERT needs HCBENCH_ZENOH_TLS_KEY (set both)")
        if self.zenoh_tls_mtls and not (self.zenoh_tls_ca and self.zenoh_tls_cert):
            raise ValueError(
                "HCBENCH_ZENOH_TLS_MTLS needs HCBENCH_ZENOH_TLS_CA, HCBENCH_ZENOH_TLS_CERT "
                "and HCBENCH_ZENOH_TLS_KEY"
            )
        return self

    @field_validator("event_key")
    @classmethod
    def _event_key_is_strong(cls, value: str) -> str:
        # Anyone who guesses it can put events on every instance's dashboards.
        if value and len(value) < MIN_SECRET_LENGTH:
            raise ValueError(
                f"HCBENCH_EVENT_KEY must be at least {MIN_SECRET_LENGTH} characters "
                "(e.g. python -c 'import secrets; print(secrets.token_urlsafe(48))')"
            )
        return value

    def resolved_event_key(self) -> bytes | None:
        """The key that signs live events between instances, or None: relaying is off.

        Without HCBENCH_EVENT_KEY it is derived from HCBENCH_SECRET_KEY (never from a secret
        generated into DATA_DIR, which no other instance has), so instances that share the
        secret key agree without one more setting.
        """
        if self.event_key:
            return self.event_key.encode()
        if self.secret_key:
            return hmac.new(self.secret_key.encode(), b"hcbench live events v1", "sha256").digest()
        return None

    @property
    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{self.data_dir / 'hcbench.sqlite3'}"

    @field_validator("public_url")
    @classmethod
    def _public_url_is_an_address(cls, value: str) -> str:
        # The tablet's QR code is made of it: refuse what no tablet could open.
        if value and not value.startswith(("http://", "https://")):
            raise ValueError(
                "HCBENCH_PUBLIC_URL must be the address tablets open, starting with http:// or "
                f"https:// (for example http://192.168.1.20:8000), not {value!r}"
            )
        return value

    @property
    def resolved_public_url(self) -> str:
        if self.public_url:
            return self.public_url
        host = f"[{self.host}]" if ":" in self.host else self.host  # an IPv6 address
        return f"http://{host}:{self.port}"

    def resolved_secret_key(self) -> str:
        """The signing key: the configured one, else one generated once and kept in DATA_DIR."""
        if self.secret_key:
            return self.secret_key
        key_file = self.data_dir / "secret.key"
        if key_file.exists():
            return key_file.read_text().strip()
        self.data_dir.mkdir(parents=True, exist_ok=True)
        key = secrets.token_urlsafe(48)
        key_file.touch(mode=0o600)
        key_file.write_text(key)
        return key


@lru_cache
def get_settings() -> Settings:
    return Settings()
