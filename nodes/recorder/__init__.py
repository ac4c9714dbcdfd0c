"""Recorder node: writes the graph's messages to MCAP files, verbatim.

Subscribes ``topics`` (reliable, undecoded) to the topics of its ``topics`` parameter
(names or globs); publishes nothing but its log and stats. The format is
:mod:`messages.recording`; ``writer.py`` writes it (direct I/O, zero-copy
frames); a writer thread behind a bounded queue keeps the sockets
drained, and a full queue slows the publishers (nothing is dropped).

Commands: ``status`` (what it holds, per session) and ``split`` (finish the
current file, so it can be read while recording goes on in the next one:
what ``lightstage calibrate`` does after each recipe session).
"""
