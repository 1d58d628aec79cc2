"""One module per CLI sub-command; each exposes its typer callback ``command``, ``NAME``, ``SHORT_HELP``, ``HELP`` and ``run(args)`` (``ecoheat_server.cli``)."""
