"""The bottom layer: what every other part may use and that uses nothing of the project's."""
