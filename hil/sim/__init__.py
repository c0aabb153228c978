"""The offline reference: vehicle configuration, data files, the DBC quantiser and the one-process simulator."""
