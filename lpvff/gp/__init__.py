"""Gaussian processes: kernels, Hilbert bases, parameter functions (theta and its derivatives in rho), the kernel estimator (eq. 16, evidence, sufficient statistics), its reduction on dask (distributed) and the BLAS thread limit (threads).

Modules: basis, distributed, estimator, functions, kernels, threads.
"""
