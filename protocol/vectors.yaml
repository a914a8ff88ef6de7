# Reference vectors, worked by hand, checked from Python and from the C++ header (tests/test_protocol_*).
# A frame is COBS(header | payload | CRC-16/MCRF4XX little-endian) + 00. Header: version, source,
# destination, type, sequence, length. COBS: split the data at each 00; every run becomes (len+1) + run.

crc_check:
  input_ascii: "123456789"
  crc: 0x6F91

frames:
  - name: ESTOP, host to lead, sequence 0
    message: ESTOP
    fields: {}
    source: 0xFE
    destination: 0x00
    sequence: 0
    # data: 01 FE 00 06 00 00 | crc 0x249C -> 9C 24
    # runs: [01 FE] [06] [] [9C 24] -> 03 01 FE | 02 06 | 01 | 03 9C 24
    frame: "03 01 fe 02 06 01 03 9c 24 00"
  - name: PRESSURE_SETPOINT 5000 mV, host to lead, sequence 7
    message: PRESSURE_SETPOINT
    fields: {setpoint_mv: 5000}
    source: 0xFE
    destination: 0x00
    sequence: 7
    # data: 01 FE 00 05 07 02 | 88 13 | crc 0x4898 -> 98 48
    # runs: [01 FE] [05 07 02 88 13 98 48] -> 03 01 FE | 08 05 07 02 88 13 98 48
    frame: "03 01 fe 08 05 07 02 88 13 98 48 00"
  - name: TOKEN, lead to node 3, sequence 42
    message: TOKEN
    fields: {}
    source: 0x00
    destination: 0x03
    sequence: 42
    # data: 01 00 03 21 2A 00 | crc 0xAE32 -> 32 AE
    # runs: [01] [03 21 2A] [32 AE] -> 02 01 | 04 03 21 2A | 03 32 AE
    frame: "02 01 04 03 21 2a 03 32 ae 00"
  - name: ACK of an ESTOP (ok), lead to host, sequence 5
    message: ACK
    fields: {acked_type: 6, acked_sequence: 0, result: 0}
    source: 0x00
    destination: 0xFE
    sequence: 5
    # data: 01 00 FE 13 05 03 | 06 00 00 | crc 0x8918 -> 18 89
    # runs: [01] [FE 13 05 03 06] [] [18 89] -> 02 01 | 06 FE 13 05 03 06 | 01 | 03 18 89
    frame: "02 01 06 fe 13 05 03 06 01 03 18 89 00"
