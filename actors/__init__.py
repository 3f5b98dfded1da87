"""The actors: each one is its own OS process with its own Zenoh session.

An actor is a module with two functions, listed once in actors/registry.py:

- ``add_arguments(parser)`` declares the actor's own options on an argparse parser. The bus
  options (``--config``, ``--connect``, ``--listen``, ``--site``) are added by the CLI for every
  actor; an actor that takes the pad's size declares ``--grid`` with ``registry.add_grid_argument``.
- ``run(actor, args)`` gets an open ``runtime.Actor`` and the parsed options. It subscribes and
  serves what it needs, logs "<name> ready", and returns when ``actor.run_until_stopped()`` does.
  The CLI closes the session however ``run`` ends.

Actor logic takes a ``runtime.Bus`` (publish, subscribe, query, serve, log), which ``Actor`` is,
so that unit tests can run it on an in-memory bus (tests/fakes.py) in milliseconds.
"""
