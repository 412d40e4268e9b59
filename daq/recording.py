"""The hilnav recording (MCAP, format version 1): one import point for writer and reader.

See docs/recording-format.md for the channels, block layout, metadata and time semantics.
"""

from daq.recording_format import (
    CAN_ERROR,
    CAN_EXTENDED,
    CAN_REMOTE,
    CAN_RX,
    FORMAT_VERSION,
    SOURCE_KINDS,
    decode_block,
    encode_block,
)
from daq.recording_reader import Block, Event, RecordingReader, SourceInfo
from daq.recording_writer import RecordingWriter

__all__ = [
    "CAN_ERROR",
    "CAN_EXTENDED",
    "CAN_REMOTE",
    "CAN_RX",
    "FORMAT_VERSION",
    "SOURCE_KINDS",
    "Block",
    "Event",
    "RecordingReader",
    "RecordingWriter",
    "SourceInfo",
    "decode_block",
    "encode_block",
]
