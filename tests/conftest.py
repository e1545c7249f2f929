"""Shared test settings: hypothesis without deadlines (the first call of a kernel compiles)."""

from hypothesis import settings

settings.register_profile("cybercarpet", deadline=None, max_examples=200)
settings.load_profile("cybercarpet")
