"""MAVLink 2 message signing: mission keys, signing codecs, and the receive-side check.

The wire format is MAVLink 2's (https://mavlink.io/en/guide/message_signing.html): a signed frame
carries ``link_id`` (1 byte), a 48-bit ``timestamp`` (units of 10 µs since 2015-01-01 00:00 GMT)
and ``signature = SHA-256(secret_key ‖ frame[:-6])[:6]``. pymavlink signs outgoing frames
(:func:`enable_signing`). Incoming frames are checked here rather than by pymavlink's parser
because pymavlink (2.4.50) records a stream's timestamp *before* comparing the signature, so one
forged frame with a far-future timestamp would make every later genuine frame of that stream look
like a replay; and because its parser only says "Invalid signature", not why.

:class:`SignatureCheck` accepts a frame only if, in this order:

1. it is signed (``unsigned``),
2. its signature matches the key (``bad signature``: another key, or altered bytes),
3. its link id is the one expected for its source (``link id``; the bus uses link id = system id),
4. its timestamp is within ``window_s`` of our clock, when a window is set (``outside window``),
5. its timestamp is newer than the newest accepted from that stream ``(link id, system, component)``
   (``replay``).

Only frames that pass update the stream's newest timestamp. Keys never appear in logs, errors or
status output: :func:`key_id` (a truncated SHA-256 of the key) identifies one instead.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from swarm_ctl.errors import ConfigError

KEY_BYTES = 32
#: MAVLink signing epoch (2015-01-01 00:00:00 GMT) in Unix seconds.
SIGNING_EPOCH_UNIX_S = 1420070400
#: Signing timestamp units per second (10 µs).
TICKS_PER_S = 100_000
_SIGNATURE_BLOCK = 13  # link id (1) + timestamp (6) + signature (6)
_V2_MAGIC = 0xFD

REJECT_REASONS = ("unsigned", "bad signature", "link id", "outside window", "replay")


# --------------------------------------------------------------------------------------------
# keys
# --------------------------------------------------------------------------------------------
def generate_key() -> bytes:
    """32 random bytes from the OS's CSPRNG."""
    return secrets.token_bytes(KEY_BYTES)


def key_id(key: bytes) -> str:
    """A short public identifier of ``key`` (first 8 hex digits of SHA-256(key)) for logs/status."""
    return hashlib.sha256(b"swarm-ctl key id\0" + key).hexdigest()[:8]


def derive_key(key: bytes, purpose: str) -> bytes:
    """An independent 32-byte key for ``purpose`` (e.g. one vehicle's link): SHA-256(key ‖ purpose).

    A vehicle that learns its link key (SETUP_SIGNING) cannot sign bus traffic with it."""
    return hashlib.sha256(key + b"\0swarm-ctl\0" + purpose.encode()).digest()


def parse_key(text: str, where: str) -> bytes:
    """A key written as 64 hex digits (whitespace around it ignored). Errors never show the text."""
    s = text.strip()
    try:
        key = bytes.fromhex(s)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(where, f"a signing key must be {2 * KEY_BYTES} hex digits "
                                 "(write one with `swarm-ctl keygen PATH`)")
    return key


def read_key_file(path: str | os.PathLike, where: str = "key_file") -> bytes:
    """Read a key file; refuse one that the group or others may read or write (like ssh does)."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except FileNotFoundError:
        raise ConfigError(where, f"{p}: key file not found (`swarm-ctl keygen {p}` writes one)") from None
    except OSError as exc:
        raise ConfigError(where, f"{p}: cannot read key file ({exc.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(where, f"{p}: not a regular file")
    if st.st_mode & 0o077:
        raise ConfigError(where, f"{p}: key file is accessible by group/others (mode "
                                 f"{stat.S_IMODE(st.st_mode):04o}); run `chmod 600 {p}`")
    try:
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError):
        raise ConfigError(where, f"{p}: cannot read key file as text") from None
    return parse_key(text, f"{where} ({p})")


def read_key_env(name: str, where: str = "key_env", environ: dict[str, str] | None = None) -> bytes:
    """Read a key from environment variable ``name`` (its value is never shown)."""
    env = os.environ if environ is None else environ
    text = env.get(name)
    if not text:
        raise ConfigError(where, f"environment variable {name} is not set (or empty)")
    return parse_key(text, f"{where} (${name})")


def load_key(key_file: str | None, key_env: str | None, where: str = "bus.signing") -> bytes | None:
    """The mission key from a key file or an environment variable (None when neither is named)."""
    if key_file is not None:
        return read_key_file(key_file, f"{where}.key_file")
    if key_env is not None:
        return read_key_env(key_env, f"{where}.key_env")
    return None


def vehicle_link_key(cfg, system_id: int) -> bytes | None:
    """The signing key of vehicle ``system_id``'s link under ``cfg`` (a MissionConfig): None unless
    ``link_signing: required``; else derived from the mission key, one per vehicle."""
    if cfg.link_signing != "required":
        return None
    key = load_key(cfg.bus.signing.key_file, cfg.bus.signing.key_env)
    if key is None:
        raise ConfigError("link_signing", "required needs the mission key (bus.signing)")
    return derive_key(key, f"vehicle link {int(system_id)}")


def write_key_file(path: str | os.PathLike, key: bytes | None = None, *, force: bool = False) -> bytes:
    """Write ``key`` (default: a new one) as hex to ``path``, created 0600 (never readable by others,
    not even for an instant); refuses to overwrite unless ``force``. Returns the key."""
    key = generate_key() if key is None else key
    if len(key) != KEY_BYTES:
        raise ValueError(f"key must be {KEY_BYTES} bytes")
    p = Path(path)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | (0 if force else os.O_EXCL) | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(p, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file (force) keeps its old mode otherwise
        os.write(fd, (key.hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return key


# --------------------------------------------------------------------------------------------
# timestamps and signing codecs
# --------------------------------------------------------------------------------------------
def signing_timestamp(unix_s: float | None = None) -> int:
    """MAVLink signing timestamp (10 µs units since 2015-01-01 GMT) of ``unix_s`` (default: now)."""
    t = time.time() if unix_s is None else unix_s
    return int((t - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


def enable_signing(mav: mavlink2.MAVLink, key: bytes, link_id: int) -> None:
    """Make pymavlink codec ``mav`` sign everything it packs with ``key`` on ``link_id``."""
    if len(key) != KEY_BYTES or not 0 <= link_id <= 255:
        raise ValueError("signing needs a 32-byte key and a link id in 0..255")
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp()


def refresh_timestamp(mav: mavlink2.MAVLink, now_ticks: int | None = None) -> None:
    """Before packing: the next timestamp is ``max(last + 1, now)`` — monotonic per stream (pymavlink
    adds 1 per frame) and following the wall clock, so receivers' replay windows accept it."""
    now = signing_timestamp() if now_ticks is None else now_ticks
    if now > mav.signing.timestamp:
        mav.signing.timestamp = now


def is_signed_frame(buf: bytes | bytearray) -> bool:
    """A MAVLink 2 frame with the SIGNED incompatibility flag (and room for the signature block)."""
    return len(buf) > 12 + _SIGNATURE_BLOCK and buf[0] == _V2_MAGIC and bool(buf[2] & 0x01)


def frame_signature_fields(buf: bytes | bytearray) -> tuple[int, int]:
    """(link_id, timestamp) of a signed frame."""
    link_id = buf[-13]
    ts = int.from_bytes(buf[-12:-6], "little")
    return link_id, ts


class SignatureCheck:
    """Receive-side check of signed MAVLink 2 frames (see the module docstring for the order).

    ``expected_link_id(system_id, component_id) -> int | None``: the link id a source must use
    (None: any). ``window_s`` None = no clock window (only the per-stream monotonic check — for
    autopilots whose signing clock is not the wall clock). ``clock`` returns a signing timestamp.
    """

    def __init__(self, key: bytes, *, window_s: float | None = None,
                 expected_link_id: Callable[[int, int], int | None] | None = None,
                 clock: Callable[[], int] = signing_timestamp, max_streams: int = 4096) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"key must be {KEY_BYTES} bytes")
        self._key = key
        self._window = None if window_s is None else int(window_s * TICKS_PER_S)
        self._expected = expected_link_id
        self._clock = clock
        self._newest: dict[tuple[int, int, int], int] = {}
        self._max_streams = max_streams

    def check(self, msg: mavlink2.MAVLink_message) -> str | None:
        """None if ``msg`` is acceptable, else the reason (one of :data:`REJECT_REASONS`)."""
        buf = msg.get_msgbuf()
        if not is_signed_frame(buf):
            return "unsigned"
        if hashlib.sha256(self._key + bytes(buf[:-6])).digest()[:6] != bytes(buf[-6:]):
            return "bad signature"
        link_id, ts = frame_signature_fields(buf)
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if self._expected is not None:
            want = self._expected(sysid, compid)
            if want is not None and link_id != want:
                return "link id"
        if self._window is not None and abs(ts - self._clock()) > self._window:
            return "outside window"
        stream = (link_id, sysid, compid)
        newest = self._newest.get(stream)
        if newest is not None and ts <= newest:
            return "replay"
        if newest is None and len(self._newest) >= self._max_streams:
            self._newest.pop(next(iter(self._newest)))  # bounded memory; only genuine streams get here
        self._newest[stream] = ts
        return None
