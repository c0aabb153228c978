"""What was recorded: CAN log writers and run folders (run.json), log readers and the DBC decoder, playback."""
