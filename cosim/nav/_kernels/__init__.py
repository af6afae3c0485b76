"""Private numba kernels of ``cosim.nav``; the public modules read like the equations.

Each public module says which kernel implements which of its equations, and the tests check
every kernel against its readable numpy counterpart:

``scalar``
    the one scalar earth-model (radii, normal gravity, earth and transport rate), quaternion and
    3 × 3 helper set that every kernel uses (the scalar forms of ``cosim.geo``).
``strapdown``
    ``mechanize_in_place``: the strapdown of ``cosim.nav.strapdown`` (paper eq. (3)).
``ekf``
    the covariance epoch and the Joseph-form position and heading updates of
    ``cosim.nav.ekf``, and the Cholesky test of its divergence guard.
``navigator``
    the innovation and the closed-loop feedback of ``cosim.nav.navigator``.
``fusion``, ``fdi``, ``integrity``
    the sums over IMUs of ``cosim.nav.fusion``, the parity tests of ``cosim.nav.fdi`` and the
    monitor epoch of ``cosim.nav.integrity``.

Numba caches a kernel keyed on its own file only. A module whose kernels compile in functions
or constants of another ``cosim`` module declares that module's kernel digest in
``NUMBA_DEPENDS``, and a test keeps the digests current: editing a helper changes its
dependents' files too, which retires their cached machine code.
"""
