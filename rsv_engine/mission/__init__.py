"""What a user asks for: the scenario and its validation, live edits, presets, the geographic frame."""
