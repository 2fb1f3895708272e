"""``groundstation tune``: Optuna searches the flow-law gains over sweeps of lockstep missions.

:mod:`.spec` reads the tune file (a sweep file plus a ``[tune]`` table),
:mod:`.objective` scores a trial's rows (pure), :mod:`.run` drives the study
(each trial one sweep on Dask, the study in a journal file so it resumes) and
judges the best gains against the defaults on held-out seeds, :mod:`.report`
writes the page.
"""
