"""`--cluster ADDRESS`, the option that `deri datagen`, `deri eval` and `deri sweep` share (docs/cluster.md)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import typer

CLUSTER_HELP = ("Run the work as Ray tasks: HOST:PORT (or ray://HOST:PORT) of a running Ray head, auto for the "
                "cluster this machine joined with `ray start`, or local for a Ray instance here with --workers "
                "CPUs; same results as --workers (docs/cluster.md; needs pip install 'deri\\[cluster]').")


def cluster_option() -> str | None:
    return typer.Option(None, "--cluster", metavar="ADDRESS", help=CLUSTER_HELP)


@contextmanager
def cluster_or_none(address: str | None, workers: int) -> Iterator[object | None]:
    """The connected cluster for `address` (None without --cluster), shut down on the way out."""
    if address is None:
        yield None
        return
    from app.core.cluster import connect

    with connect(address, workers) as cluster:
        yield cluster
