"""lpvff.gp.threads: the heavy linear algebra runs on a fixed number of BLAS threads, whatever the
caller's thread pool, unless the user chose one."""
import numpy  # noqa: F401 - loads the BLAS whose threads are counted
import pytest
from threadpoolctl import threadpool_info, threadpool_limits

from lpvff.gp.threads import LIMIT_ENV, USER_ENV, blas_limit, limited_blas


def _blas_threads():
    return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


@pytest.fixture
def clean_env(monkeypatch):
    for k in (LIMIT_ENV, *USER_ENV):
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


def test_limit_follows_the_environment(clean_env):
    assert blas_limit() == 1
    clean_env.setenv("OPENBLAS_NUM_THREADS", "2")
    assert blas_limit() == 1          # the process's pools do not change the package's results
    clean_env.setenv(LIMIT_ENV, "3")
    assert blas_limit() == 3
    clean_env.setenv(LIMIT_ENV, "0")
    assert blas_limit() is None
    clean_env.setenv(LIMIT_ENV, "many")
    with pytest.raises(ValueError, match=LIMIT_ENV):
        blas_limit()


def test_inside_the_limit_blas_runs_on_one_thread(clean_env):
    with threadpool_limits(limits=2, user_api="blas"):
        with limited_blas():
            assert _blas_threads() == {1}
        assert _blas_threads() == {2}                  # restored on the way out


def test_a_nested_limited_block_leaves_the_pools_alone(clean_env, monkeypatch):
    """Setting the limit costs milliseconds (threadpoolctl), so a block inside one already limited
    to the same count does not set it again; after the outer block the caller's pools are back."""
    from lpvff.gp import threads

    calls = []
    controller = threads._controller()
    real = controller.limit
    monkeypatch.setattr(controller, "limit", lambda **kw: calls.append(kw) or real(**kw))
    with threadpool_limits(limits=2, user_api="blas"):
        with limited_blas():
            with limited_blas():
                assert _blas_threads() == {1}
            assert _blas_threads() == {1}
        assert _blas_threads() == {2}
        assert len(calls) == 1
        with limited_blas():                   # a new outermost block sets it again
            assert _blas_threads() == {1}
        assert len(calls) == 2
