"""Every claim the papers make about their simulations, measured (the table of
``cybercarpet reproduce``), must hold under its stated criterion."""

from __future__ import annotations

import pytest

from cybercarpet.analysis.claims import Runs, evaluate


@pytest.fixture(scope="module")
def claims():
    return evaluate(Runs())


def test_every_paper_claim_holds(claims):
    failed = [f"paper {c.paper}, {c.where}: {c.claim} -- measured {c.measured}"
              for c in claims if not c.holds]  # fmt: skip
    assert not failed, "\n".join(failed)


def test_claims_cover_both_papers_and_every_figure(claims):
    where = " ".join(f"{c.paper}:{c.where}" for c in claims)
    for fig in (3, 4, 5, 6, 7, 8, 9):
        assert f"1:Fig. {fig}" in where or f"(Fig. {fig})" in where
    for fig in (5, 7, 8):
        assert f"Fig. {fig}" in where.split("2:", 1)[1]
    assert sum(c.paper == "2" for c in claims) >= 6
