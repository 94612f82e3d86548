"""Command line of setsynth (installed as ``setsynth.cli``): parses and delegates."""
