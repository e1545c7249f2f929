"""Parameter studies: a study file (:mod:`.spec`) expands into runs, which run in chunks on an
executor (:mod:`.runner`: this machine's batch simulator and processes, or a Dask cluster)
into a Parquet dataset that resumes where it stopped; tuning with Optuna (:mod:`.tune`) and
reports (:mod:`.report`) read and write the same runs."""
