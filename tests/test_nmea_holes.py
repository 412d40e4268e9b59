"""The three GNSS decoding holes found from outside with mutated real sentences, closed."""

from __future__ import annotations

import pytest

from daq.gnss_stream import split_gnss
from daq.nmea import decode_nmea, nmea_problem, parse_nmea
from nav.exceptions import HilnavError

ZDA_BAD_DATE = b"$GPZDA,100433.90,03,26,2026,00,00*6B\r\n"  # checksum valid, month 26
ZDA_LF_AFTER_DOLLAR = b"$\nGPZDA,100244.40,01,06,2026,00,00*60\r\n"  # checksum fails over its bytes
ZDA_OK = b"$GPZDA,100244.40,01,06,2026,00,00*60\r\n"
GGA = b"$GPGGA,100244.40,5500.00000,N,03700.00000,E,1,10,0.9,180.00,M,0.00,M,,*5E\r\n"


def test_the_reference_sentences_are_what_they_claim() -> None:
    assert nmea_problem(ZDA_BAD_DATE) is None  # well framed: only the date is impossible
    assert nmea_problem(ZDA_OK) is None and nmea_problem(GGA) is None


def test_impossible_zda_date_is_an_error_or_counted_never_a_value_error() -> None:
    with pytest.raises(HilnavError, match=r"month '26' is not a whole number in \[1, 12\]"):
        parse_nmea(ZDA_BAD_DATE)
    with pytest.raises(HilnavError, match="NMEA sentence b'\\$GPZDA"):
        decode_nmea([GGA, ZDA_BAD_DATE])
    counts: dict[str, int] = {}
    d = decode_nmea([ZDA_BAD_DATE, GGA, ZDA_OK], errors="skip", counts=counts)
    assert counts["malformed"] == 1 and len(d["t_gps_ns"]) == 1  # dated by the good ZDA
    for bad in (b"$GPZDA,100433.90,30,02,2026,00,00", b"$GPRMC,100433.90,A,,,,,,,310426,,,A"):
        body = bad[1:]
        s = bad + b"*%02X\r\n" % _xor(body)
        with pytest.raises(HilnavError, match="no calendar date"):
            parse_nmea(s)


def _xor(b: bytes) -> int:
    c = 0
    for x in b:
        c ^= x
    return c


@pytest.mark.parametrize("junk", [b"hello", b"", b"$", b"*00", b"$GPGGA*00", b"\x00\xff"])
def test_malformed_input_to_decode_nmea_raises_hilnav_error(junk: bytes) -> None:
    with pytest.raises(HilnavError, match="NMEA sentence"):
        decode_nmea([junk])
    with pytest.raises(HilnavError, match="NMEA sentence"):
        parse_nmea(junk)
    counts: dict[str, int] = {}
    assert len(decode_nmea([junk], errors="skip", counts=counts)["t_gps_ns"]) == 0
    assert counts["malformed"] + counts["ignored"] == 1


def test_decode_nmea_refuses_non_bytes_and_one_buffer() -> None:
    with pytest.raises(HilnavError, match="expected bytes"):
        decode_nmea([123])
    with pytest.raises(HilnavError, match="not one buffer"):
        decode_nmea(GGA)


@pytest.mark.parametrize(
    ("sentence", "why"),
    [
        (ZDA_LF_AFTER_DOLLAR, "control or non-ASCII byte 0x0a at position 1"),
        (b"$GPZDA,1002\x0744.40,01,06,2026,00,00*67\r\n", "control or non-ASCII byte 0x07"),
        (b"$GPZDA,100244.40,01,$06,2026,00,00*44\r\n", "'$' inside the sentence"),
        (b"$GPZDA,100244.40,01*06,2026,00,00*6A\r\n", "'*' inside the sentence"),
        (b"$GPZDA,100244.40,01,06,2026,00,00*61\r\n", "checksum 61 does not match its bytes (60)"),
        (b"$GPZDA,100244.40,01,06,2026,00,00*6G\r\n", "two hex digits"),
    ],
)
def test_parse_nmea_checks_the_actual_bytes(sentence: bytes, why: str) -> None:
    assert why in (nmea_problem(sentence) or "")
    with pytest.raises(HilnavError, match="NMEA sentence"):
        parse_nmea(sentence)
    pieces, stats = split_gnss(sentence + ZDA_OK)  # the splitter applies the same checks
    assert [p.data for p in pieces] == [ZDA_OK] and stats.nmea == 1
