"""The commands, one module each: ``train`` (:mod:`.train`), ``sweep``, ``compare``, ``evaluate``,
``iterate`` and ``report``; :mod:`mwmr_torch.cli` parses the command line and calls them."""
