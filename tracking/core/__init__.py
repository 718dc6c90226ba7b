"""The bottom layer: errors, option dataclasses and file rules that every other layer uses."""
