"""Each chapter's glue, in three modules per chapter: ``<chapter>.py`` (datasets to batches,
train / predict / evaluate, the thesis' tables), ``<chapter>_study.py`` (the chapter's study
through ``thesislib.study``) and ``<chapter>_cli.py`` (its ``train | eval | study`` verbs)."""
