"""The thread count of each BLAS library numpy and its neighbours loaded, as threadpoolctl sees it: what the
tests of `single_threaded_blas` and of the query path's use of it compare."""

from __future__ import annotations

from threadpoolctl import threadpool_info


def blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]
