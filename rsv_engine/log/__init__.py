"""The run log: MCAP format and schemas, the recorder and its JSON writers, the reader, replay, reports."""
