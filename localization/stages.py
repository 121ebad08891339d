"""The codes of the compiled policy stages (``localization.kernel.apply_stages``), shared by the
policies that name them and the loop that runs them: (code, p0, p1) = gating (threshold), huber
(k, iterations), geman-mcclure (c, iterations). Imports nothing, so the command line reads
``localization.policies.POLICIES`` without numba."""

STAGE_GATING, STAGE_HUBER, STAGE_GEMAN_MCCLURE = range(1, 4)
