"""The base of every error the project raises for a user to read. Each child is named for what
went wrong (PlanningError, RecordingError, QueryError, ...), and its text says what to do."""


class LlmDroneError(Exception):
    """Something went wrong that the message explains; never a bug."""
