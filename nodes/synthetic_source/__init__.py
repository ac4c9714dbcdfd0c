"""Publishes synthetic frames at a rate: the runtime's test and benchmark source.

Publishes ``frames`` (Frame); subscribes nothing. Each image is one fixed buffer made at start
(never modified, so zero-copy sends are safe); ``step`` counts messages.
"""
