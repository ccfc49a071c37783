"""Optional MAVLink 2 message signing (MAVLink "Message Signing" spec).

signature = SHA-256(secret_key + frame up to and including link_id and timestamp)[:6]; the timestamp counts
10 us units since 2015-01-01 00:00 UTC and must increase per (link_id, sysid, compid) stream.
With a key configured, incoming messages that are unsigned, wrongly signed or replayed are dropped and
counted; only the message ids PX4 also accepts unsigned (RADIO_STATUS, ADSB_VEHICLE, COLLISION:
PX4 src/modules/mavlink/mavlink_sign_control.cpp) pass. The signature is checked before the stream's
timestamp is advanced, so a forged frame cannot lock a stream out.
"""

from __future__ import annotations

import enum
import hashlib
import time
from dataclasses import dataclass, field
from pathlib import Path

from px4mix.errors import ConfigError, InputFileError

SIGNATURE_LEN = 13  # link_id (1) + timestamp (6) + signature (6)
IFLAG_SIGNED = 0x01
EPOCH_2015_UNIX_S = 1420070400
NEW_STREAM_MAX_AGE_TICKS = 60 * 100_000  # a new stream may lag our clock by at most 60 s (MAVLink spec)
PX4_UNSIGNED_WHITELIST = frozenset({109, 246, 247})  # RADIO_STATUS, ADSB_VEHICLE, COLLISION


class SignatureVerdict(enum.Enum):
    NOT_REQUIRED = "not_required"  # no key configured
    VALID = "valid"
    WHITELISTED = "whitelisted"  # unsigned but on the accept list
    UNSIGNED = "unsigned"
    BAD_SIGNATURE = "bad_signature"
    REPLAYED = "replayed"

    @property
    def accepted(self) -> bool:
        return self in (SignatureVerdict.NOT_REQUIRED, SignatureVerdict.VALID, SignatureVerdict.WHITELISTED)


def signing_timestamp_now() -> int:
    return int((time.time() - EPOCH_2015_UNIX_S) * 100_000)


def key_from_passphrase(passphrase: str) -> bytes:
    """32-byte key as MAVProxy and QGroundControl derive it: SHA-256 of the passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    """A key file: 64 hex characters, or exactly 32 raw bytes."""
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{path}: signing key file not found")
    raw = path.read_bytes()
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            pass
    if len(raw) == 32:
        return raw
    raise ConfigError(f"{path}: signing key must be 64 hex characters or 32 raw bytes, got {len(raw)} bytes")


def compute_signature(secret_key: bytes, frame_without_signature: bytes) -> bytes:
    """The 6 signature bytes for a frame ending in link_id + 6-byte timestamp."""
    return hashlib.sha256(secret_key + frame_without_signature).digest()[:6]


@dataclass
class SigningStats:
    valid: int = 0
    whitelisted: int = 0
    unsigned_rejected: int = 0
    bad_signature_rejected: int = 0
    replay_rejected: int = 0

    @property
    def rejected(self) -> int:
        return self.unsigned_rejected + self.bad_signature_rejected + self.replay_rejected


@dataclass
class MessageSigner:
    """Checks incoming frames and configures pymavlink encoders to sign outgoing ones."""

    secret_key: bytes
    link_id: int = 0
    accept_unsigned_ids: frozenset[int] = PX4_UNSIGNED_WHITELIST
    stats: SigningStats = field(default_factory=SigningStats)
    _stream_ts: dict[tuple[int, int, int], int] = field(default_factory=dict, repr=False)
    _timestamp: int = field(default_factory=signing_timestamp_now, repr=False)

    def __post_init__(self) -> None:
        if len(self.secret_key) != 32:
            raise ConfigError(f"signing key must be 32 bytes, got {len(self.secret_key)}")
        if not 0 <= self.link_id <= 255:
            raise ConfigError(f"signing link_id must be 0..255, got {self.link_id}")

    def verify(self, frame: bytes, msg_id: int, src_system: int, src_component: int) -> SignatureVerdict:
        signed = len(frame) > SIGNATURE_LEN and frame[0] == 0xFD and (frame[2] & IFLAG_SIGNED)
        if not signed:
            if msg_id in self.accept_unsigned_ids:
                self.stats.whitelisted += 1
                return SignatureVerdict.WHITELISTED
            self.stats.unsigned_rejected += 1
            return SignatureVerdict.UNSIGNED
        body, sig = bytes(frame[:-6]), bytes(frame[-6:])
        if compute_signature(self.secret_key, body) != sig:
            self.stats.bad_signature_rejected += 1
            return SignatureVerdict.BAD_SIGNATURE
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        key = (link_id, src_system, src_component)
        last = self._stream_ts.get(key)
        if (last is not None and ts <= last) or (last is None and ts + NEW_STREAM_MAX_AGE_TICKS < self._timestamp):
            self.stats.replay_rejected += 1
            return SignatureVerdict.REPLAYED
        self._stream_ts[key] = ts
        self._timestamp = max(self._timestamp, ts)
        self.stats.valid += 1
        return SignatureVerdict.VALID

    def configure_encoder(self, mav) -> None:
        """Make a pymavlink MAVLink object sign everything it packs."""
        mav.signing.secret_key = self.secret_key
        mav.signing.link_id = self.link_id
        mav.signing.timestamp = max(self._timestamp, signing_timestamp_now())
        mav.signing.sign_outgoing = True
