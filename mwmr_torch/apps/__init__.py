"""The commands, one module each: ``train`` (:mod:`.train`), ``sweep``, ``compare``, ``evaluate``
and ``report``; :mod:`mwmr_torch.cli` parses the command line and calls them."""
