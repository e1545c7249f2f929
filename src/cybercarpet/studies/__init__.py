"""Parameter studies: a study spec, its runs on an executor, the Parquet dataset they write,
and the report over that dataset (:mod:`.report`; docs/studies.md)."""
