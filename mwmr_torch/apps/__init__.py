"""The commands, one module each: ``train`` (:mod:`.train`), ``sweep``, ``bench``, ``compare``,
``evaluate``, ``optimum``, ``iterate`` and ``report`` (with ``table`` and ``diagnose``); :mod:`.batch`
and :mod:`.jobs` run a sweep's and a bench's batches (:mod:`.budgeted`: on workers with a
wall-clock budget; :mod:`.precompile`: a bench's structures compiled beside it). Each drives runs through the engine's run session
(:mod:`mwmr_torch.engine.session`); :mod:`mwmr_torch.cli` parses the command line, calls them and
prints."""
