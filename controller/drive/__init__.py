"""The drive protocol, master side: DBC frames, NMT, SDO, EMCY and the CiA 402 state machine."""
