"""The CAN layer: the DBC codec with its E2E fields (CRC-8, alive counter) and the bus kinds."""
