"""Online runtime of setsynth (installed as ``setsynth.runtime``).

Not implemented yet: the grid DMPC, DRHC-LF crossing and topology switching
are the subject of the online-runtime issue. This package must stay light:
it imports neither cvxpy nor pycddlib.
"""


def simulate(*args, **kwargs):
    raise NotImplementedError("setsynth.runtime.simulate is not implemented yet (online runtime issue)")
