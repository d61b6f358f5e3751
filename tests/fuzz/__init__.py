"""Coverage-guided fuzzing of the parsers: targets (``targets``), their corpora (``corpus/<target>/``), and the seed
writer (``seeds``). ``bench/atheris_fuzz.py`` runs the targets under Atheris; ``tests/test_fuzz_corpus.py`` replays
every corpus file in CI."""
