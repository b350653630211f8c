"""The Zenoh wire contract between robots and the hcbench server, importable on either side.

``keys`` (key expressions), ``schemas`` (the payloads, as pydantic models), ``zenoh_config``
(opening sessions with discovery off) and ``clock`` (aware UTC timestamps). It depends on
pydantic and zenoh only, never on the server (``app``); ``docs/robot-integration.md`` is its
prose form.
"""
