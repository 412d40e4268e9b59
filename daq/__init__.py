"""daq — the wire (HG1700-style serial, CAN profile, NMEA/UBX) and the MCAP recording format."""
