"""Helpers shared by the test modules: dataset builders, references, the tiny network and the
toy trainer. Test modules import from here, never from each other (pytest puts ``tests/`` on
``sys.path``)."""
