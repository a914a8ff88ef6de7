"""Host library: serial link, bus client, diagnostics, calibration, joint control, spool and pressure drivers."""
