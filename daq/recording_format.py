"""Recording format version 1: constants, topic names and the block codec.

A *block* is the payload of one MCAP message on a raw or truth channel: a handful of
named little-endian numpy arrays (docs/recording-format.md, "Block layout"):

    magic  b"HNB1"                      4 bytes
    n_arrays                            uint32
    n_arrays descriptors:
        name_len uint8, name (ASCII), dtype_len uint8, dtype (numpy str, e.g. "<i8"),
        ndim uint8, shape ndim × uint64
    zero padding to a multiple of 8 bytes
    each array's C-order bytes, each padded with zeros to a multiple of 8 bytes

Times inside blocks are int64 nanoseconds on the recording's clock.
"""

from __future__ import annotations

import functools
import math
import struct

import numpy as np

from nav.exceptions import HilnavError

#: the version of the recording format this code writes and the newest it reads
FORMAT_VERSION = 1

#: MCAP header profile of hilnav recordings
PROFILE = "hilnav"

#: MCAP message encoding of block channels
BLOCK_ENCODING = "hilnav.block"

SOURCE_KINDS = ("imu-serial", "can", "gnss-nmea", "gnss-ubx", "gnss-mixed")
BYTES_KINDS = ("imu-serial", "gnss-nmea", "gnss-ubx", "gnss-mixed")

#: metadata record names reserved by the format
META_HILNAV = "hilnav"
META_RECORDING = "recording"
META_SOURCE_PREFIX = "hilnav.source."
META_RECOVERY = "hilnav.recovery"

RAW_PREFIX = "/raw/"
TRUTH_PREFIX = "/truth/"
DECODED_PREFIX = "/decoded/"
EVENTS_TOPIC = "/events"

#: CAN flag bits (the ``flags`` array of CAN blocks)
CAN_EXTENDED = 1
CAN_REMOTE = 2
CAN_ERROR = 4
CAN_RX = 8
#: CAN FD frame (``dlc`` then holds the payload length in bytes, one of CAN_FD_LENGTHS), bit-rate
#: switch, error-state indicator. A block whose frames carry more than 8 bytes has ``data`` (n, 64).
CAN_FD = 16
CAN_BRS = 32
CAN_ESI = 64
CAN_FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)

_MAGIC = b"HNB1"
_ALLOWED_DTYPES = frozenset(["|u1", "|i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f4", "<f8", "|b1"])


_DTYPES = {c: np.dtype(c) for c in _ALLOWED_DTYPES}
_ZEROS = bytes(8)


def _pad8(n: int) -> int:
    return (-n) % 8


def encode_block(arrays: dict[str, np.ndarray]) -> bytes:
    """Serialise named arrays (allowed dtypes: (u)int8–64, float32/64, bool) into one block."""
    return b"".join(encode_block_parts(arrays))


def encode_block_parts(arrays: dict[str, np.ndarray]) -> list[bytes | memoryview]:
    """The block of `encode_block` as a list of buffers whose concatenation it is: the header,
    then each array's bytes (a view of the array when it is C-contiguous and little-endian, so
    the caller must not modify the arrays while it holds the list) and its padding."""
    key: list[tuple[str, str, tuple[int, ...]]] = []
    out: list[bytes | memoryview] = [b""]
    for name, a in arrays.items():
        _add_array(name, a, key, out)
    out[0] = _header(tuple(key))
    return out


def _add_array(name: str, a: np.ndarray, key: list, out: list) -> None:
    if a.dtype.byteorder == ">":
        a = a.astype(a.dtype.newbyteorder("<"))
    key.append((name, a.dtype.str, a.shape))
    if not a.flags.c_contiguous:
        a = np.ascontiguousarray(a)
    nb = a.nbytes
    if nb:
        out.append(a.data.cast("B") if a.ndim != 1 or a.data.format != "B" else a.data)
        if nb & 7:
            out.append(_ZEROS[: 8 - (nb & 7)])


class BlockRows:
    """Named arrays with a common leading dimension (rows), cut into blocks of consecutive rows
    without copying: ``parts(i0, i1, extra)`` is ``encode_block_parts({k: v[i0:i1]} | extra)``.
    The per-array work (byte order, contiguity, a byte view) is done once here, not per block;
    the caller must not modify the arrays while it holds the parts."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.cols = []
        self._heads: dict[int, tuple[bytes, int]] = {}  # rows → (header, block size in bytes)
        for name, a in arrays.items():
            code = _LITTLE.get(a.dtype)
            if code is None or a.ndim < 1:
                if a.ndim < 1:
                    raise HilnavError(f"block array {name!r}: needs a leading (row) dimension")
                if a.dtype.byteorder == ">":
                    a = a.astype(a.dtype.newbyteorder("<"))
                code = a.dtype.str
            if not a.flags.c_contiguous:
                a = np.ascontiguousarray(a)
            shape = a.shape
            row = a.itemsize * (math.prod(shape[1:]) if len(shape) > 1 else 1)
            view = a.data.cast("B") if a.nbytes else memoryview(b"")
            self.cols.append((name, code, shape[1:], row, view))

    def parts(self, i0: int, i1: int, extra: dict[str, np.ndarray] | None = None) -> list[bytes | memoryview]:
        n = i1 - i0
        out: list[bytes | memoryview] = [b""]
        for _name, _code, _trailing, row, view in self.cols:
            nb = n * row
            if nb:
                out.append(view[i0 * row : i0 * row + nb])
                if nb & 7:
                    out.append(_ZEROS[: 8 - (nb & 7)])
        if extra:
            key = [(name, code, (n, *trailing)) for name, code, trailing, _, _ in self.cols]
            for name, a in extra.items():
                _add_array(name, a, key, out)
            out[0] = _header(tuple(key))
            return out
        head = self._heads.get(n)
        if head is None:
            h = _header(tuple((name, code, (n, *trailing)) for name, code, trailing, _, _ in self.cols))
            head = self._heads[n] = (h, len(h) + sum(-(-n * c[3] // 8) * 8 for c in self.cols))
        out[0] = head[0]
        return out

    def size(self, n: int) -> int:
        """Bytes of a block of n rows without extra arrays (after a `parts` call for n rows)."""
        return self._heads[n][1]


#: dtypes whose block code is their own str (little-endian or byte-order free), by dtype
_LITTLE = {np.dtype(c): c for c in _ALLOWED_DTYPES}


@functools.lru_cache(maxsize=256)
def _header(key: tuple[tuple[str, str, tuple[int, ...]], ...]) -> bytes:
    """Magic, count and descriptors, padded to 8 bytes (cached: blocks of a channel repeat it)."""
    head = [_MAGIC, struct.pack("<I", len(key))]
    for name, code, shape in key:
        if code not in _ALLOWED_DTYPES:
            raise HilnavError(
                f"block array {name!r}: dtype {code} not allowed "
                f"(allowed: {', '.join(sorted(_ALLOWED_DTYPES))})"
            )
        nb = name.encode("ascii")
        head.append(
            struct.pack(
                f"<B{len(nb)}sB{len(code)}sB{len(shape)}Q",
                len(nb),
                nb,
                len(code),
                code.encode(),
                len(shape),
                *shape,
            )
        )
    h = b"".join(head)
    return h + _ZEROS[: _pad8(len(h))]


def decode_block(buf: bytes, where: str = "block") -> dict[str, np.ndarray]:
    """Parse a block into read-only arrays that view ``buf`` (no copy); ``where`` names it in errors."""
    try:
        if buf[:4] != _MAGIC:
            raise HilnavError(f"{where}: not a hilnav block (bad magic {bytes(buf[:4])!r})")
        (n,) = struct.unpack_from("<I", buf, 4)
        pos = 8
        descs = []
        for _ in range(n):
            ln = buf[pos]
            name = buf[pos + 1 : pos + 1 + ln].decode("ascii")
            pos += 1 + ln
            ld = buf[pos]
            code = buf[pos + 1 : pos + 1 + ld].decode("ascii")
            pos += 1 + ld
            dt = _DTYPES.get(code)
            if dt is None:
                raise HilnavError(f"{where}: array {name!r} has unsupported dtype {code!r}")
            nd = buf[pos]
            shape = struct.unpack_from(f"<{nd}Q", buf, pos + 1)
            pos += 1 + 8 * nd
            descs.append((name, dt, shape))
        pos += _pad8(pos)
        out: dict[str, np.ndarray] = {}
        size = len(buf)
        for name, dt, shape in descs:
            count = math.prod(shape)
            nbytes = count * dt.itemsize
            if pos + nbytes > size:
                raise HilnavError(f"{where}: array {name!r} runs past the end of the block")
            a = np.frombuffer(buf, dtype=dt, count=count, offset=pos)
            out[name] = a.reshape(shape) if len(shape) != 1 else a
            pos += nbytes + _pad8(nbytes)
        return out
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        if isinstance(exc, HilnavError):
            raise
        raise HilnavError(f"{where}: corrupt block ({exc})") from None
