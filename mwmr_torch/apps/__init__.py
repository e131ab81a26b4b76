"""The commands, one module each: ``train`` (:mod:`.train`), ``sweep``, ``bench``, ``compare``,
``evaluate``, ``optimum``, ``iterate`` and ``report`` (with :mod:`.batch` and :mod:`.jobs`, which run a sweep's
and a bench's batches); :mod:`mwmr_torch.cli` parses the command line and calls them."""
