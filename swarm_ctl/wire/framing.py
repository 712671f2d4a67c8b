"""Cutting a MAVLink byte stream (TCP, serial) into frames, resynchronising after garbage and cut frames.

A stream has no datagram boundaries: a frame may arrive in pieces, garbage may sit between frames,
and a frame may be cut short (a serial line that lost bytes, a TCP peer that died mid-write).
:class:`StreamFramer` scans for a start byte (0xFD MAVLink 2, 0xFE MAVLink 1), waits until the
whole frame announced by its header is there::

    MAVLink 2: total = 10 (header) + len + 2 (CRC) [+ 13 (signature) if incompat_flags & SIGNED]
    MAVLink 1: total =  6 (header) + len + 2 (CRC)

and decodes it with pymavlink. A frame that fails (bad CRC, bad signature, bad flags) costs **one
byte**, not its announced length: scanning restarts at the next byte, so a good frame that follows a
cut one is found (pymavlink's own stream parser skips the whole announced length and loses it).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

_STX_V2, _STX_V1 = 0xFD, 0xFE
_HEADER_V2, _HEADER_V1 = 10, 6
_CRC_LEN, _SIGNATURE_LEN = 2, 13
_IFLAG_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED


# --------------------------------------------------------------------------------------------
# framing
# --------------------------------------------------------------------------------------------
def _next_stx(buf: bytearray, start: int) -> int:
    """Index of the next MAVLink start byte at or after ``start``, or -1."""
    a, b = buf.find(_STX_V2, start), buf.find(_STX_V1, start)
    if a < 0:
        return b
    return a if b < 0 else min(a, b)


def _frame_length(buf: bytearray, i: int) -> int:
    """Total length of the frame whose start byte is ``buf[i]``: 0 = header not complete yet,
    −1 = not a valid header (incompat_flags other than SIGNED)."""
    if len(buf) - i < 3:
        return 0
    if buf[i] == _STX_V1:
        return _HEADER_V1 + buf[i + 1] + _CRC_LEN
    flags = buf[i + 2]
    if flags & ~_IFLAG_SIGNED:
        return -1
    return _HEADER_V2 + buf[i + 1] + _CRC_LEN + (_SIGNATURE_LEN if flags & _IFLAG_SIGNED else 0)


class StreamFramer:
    """Cuts a MAVLink byte stream into messages; resynchronises one byte at a time after a bad frame.

    ``feed(data)`` returns what the bytes completed, in order: decoded messages, and
    ``MAVLink_bad_data`` for garbage runs ("Bad prefix") and for frames that failed to decode (the
    decoder's reason: CRC, signature, length). A partial frame at the end waits for more bytes;
    :meth:`reset` drops it (returning its length) when the stream breaks.

    A frame of an id the dialect does not know cannot have its CRC checked (its CRC_EXTRA is
    unknown), so a cut frame can pass for one. It is accepted as that unknown message unless a
    frame that *does* check starts inside it: then the bytes before that frame are a bad frame.
    """

    def __init__(self, parser: mavlink2.MAVLink) -> None:
        self._parser = parser
        self._buf = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back as the start of a frame still to come."""
        return len(self._buf)

    def reset(self) -> int:
        n = len(self._buf)
        self._buf.clear()
        return n

    def _decode(self, buf: bytearray, i: int, total: int):
        """The message of the complete frame at ``i``, or the MAVError's reason."""
        try:
            return self._parser.decode(bytearray(buf[i:i + total]))
        except mavlink2.MAVError as exc:
            return exc.message

    def _checked_frame_inside(self, buf: bytearray, i: int, total: int) -> int:
        """Start of a complete frame that decodes to a known message inside ``buf[i+1 : i+total]``, or −1."""
        k = _next_stx(buf, i + 1)
        while 0 <= k < i + total:
            n = _frame_length(buf, k)
            if n > 0 and k + n <= len(buf):
                got = self._decode(buf, k, n)
                if not isinstance(got, str) and got.get_msgId() != mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                    return k
            k = _next_stx(buf, k + 1)
        return -1

    def feed(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        buf = self._buf
        buf += data
        out: list[mavlink2.MAVLink_message] = []
        i, n = 0, len(buf)
        while i < n:
            j = _next_stx(buf, i)
            if j < 0:
                out.append(mavlink2.MAVLink_bad_data(bytes(buf[i:]), "Bad prefix"))
                i = n
                break
            if j > i:
                out.append(mavlink2.MAVLink_bad_data(bytes(buf[i:j]), "Bad prefix"))
                i = j
            total = _frame_length(buf, i)
            if total < 0:
                out.append(mavlink2.MAVLink_bad_data(bytes(buf[i:i + 1]), "invalid incompat_flags"))
                i += 1
                continue
            if total == 0 or n - i < total:
                break  # the rest of this frame has not arrived yet
            got = self._decode(buf, i, total)
            if isinstance(got, str):
                out.append(mavlink2.MAVLink_bad_data(bytes(buf[i:i + 1]), got))
                i += 1  # resynchronise: the next start byte may begin a good frame inside this one
                continue
            if got.get_msgId() == mavlink2.MAVLINK_MSG_ID_UNKNOWN:
                k = self._checked_frame_inside(buf, i, total)
                if k > 0:
                    out.append(mavlink2.MAVLink_bad_data(bytes(buf[i:k]), "cut frame (bad frame)"))
                    i = k
                    continue
            out.append(got)
            i += total
        del buf[:i]
        return out
