"""Counts and checks received frames: the runtime's test and benchmark sink.

Subscribes ``frames`` (Frame); publishes nothing but its log and stats. Can be slowed down or made to crash, to test
back-pressure, respawn and required-node handling. Writes a JSON summary on
exit when ``summary_path`` is set.
"""
