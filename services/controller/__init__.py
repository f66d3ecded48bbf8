"""IBVS controller: the thesis' visual servoing action server (chapter 4, 5.4-5.5).

Pure pipeline (no bus): :mod:`features` (s, L_s, s*), :mod:`attitude` (virtual level camera),
:mod:`pid` (PID + adaptive gain), :mod:`law` (e -> cmd), :mod:`validation` (goal rules),
:mod:`params` (profiles), :mod:`servo` (per-frame state machine). :mod:`server` puts it on the
bus; :mod:`plant` is a kinematic stand-in for the simulator (tests, bench, tuning).
"""
