"""HIL test cases for any VCU: scenarios (TOML), their runner (``hil test``), reports, pytest plugin."""
