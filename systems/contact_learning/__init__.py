"""Contact mode: position-policy Q-learning from measured force and motion (docs/theory.md §10).

Plain numpy; the Drake block is :class:`systems.position_learner.PositionLearner`.

In contact mode the arm touches a Kelvin-Voigt environment (``systems/contact_environment.py``) and
the learner cannot command a force: it commands the tip's next position. Per Cartesian axis:

- state ``eta(k) = [x(k); sigma(k)]`` (x: measured tip penetration ``p_tip - p_rest`` at kT [m]);
- action ``a(k)`` = the tip position *reached* at k+1 (relabelling: ``a(k) := x(k+1)`` measured,
  not the commanded reference: the arm is not a one-step tracker and the commanded action makes
  [x, sigma] non-Markov, docs/theory.md §10). LSTD-Q is off-policy, so relabelling is allowed;
- stage cost ``r = S (x - Ud sigma)^2 + R fe^2`` (eq. 9) with fe the force averaged over the
  sample [kT, (k+1)T] (``systems.sensors.AveragingForceSensor``);
- greedy policy ``a = K eta = K1 x + K2 sigma`` from ``Q(eta, a) = z' H z``, z = [eta; a].

Fitted-force LSTD-Q (the default, ``ContactConfig.force_model = "fitted"``): the measured force
is noisy (a 2 mN sensor noise is 10 % of the contact force) and enters only the cost; with ~20
samples of memory its variance made the plain learner diverge. Per axis the measured force is
fitted as ``fm ~ w' v``, ``v = [x, u]`` (u = realized increment a - x) by exponentially weighted
least squares with a quadratic time trend (:class:`ForceFit`); the cost's force part of every
sample in the LSTD-Q window is rebuilt from the latest fit. Honest reading: the robustness comes
from the two-parameter force fit; LSTD-Q then solves the Riccati equation of the fitted force law
(docs/contact.md). ``force_model = "measured"`` is the plain learner (cost from the measured force).

The oracle (:func:`contact_oracle_gain`) is the frozen-time discounted LQR of the sampled contact,
with a cross term (docs/theory.md §10).

Modules, by concern (every public name is importable from ``systems.contact_learning``):

- :mod:`systems.contact_learning.config`: :class:`ContactConfig`, :func:`check_axes`, the force models / sources;
- :mod:`systems.contact_learning.oracle`: the sampled contact model and the oracle (the cross-term LQR);
- :mod:`systems.contact_learning.force_fit`: :class:`ForceFit`;
- :mod:`systems.contact_learning.learner`: :class:`ContactAxisLearner`;
- :mod:`systems.contact_learning.exploration`: :class:`ContactExploration`, :func:`limit_reference`.

The Q-function's basis, policy map and greedy policy are the per-axis learner's
(:mod:`systems.qlearning.qfunction`).
"""
from systems.contact_learning.config import AXIS_NAMES, FORCE_MODELS, FORCE_SOURCES, ContactConfig, check_axes
from systems.contact_learning.exploration import ContactExploration, limit_reference
from systems.contact_learning.force_fit import ForceFit
from systems.contact_learning.learner import ContactAxisLearner
from systems.contact_learning.oracle import (contact_lqr_data, contact_oracle_gain, contact_transition,
                                             discounted_lqr_gain_cross)

__all__ = ["AXIS_NAMES", "FORCE_MODELS", "FORCE_SOURCES", "ContactAxisLearner", "ContactConfig", "ContactExploration",
           "ForceFit", "check_axes", "contact_lqr_data", "contact_oracle_gain", "contact_transition",
           "discounted_lqr_gain_cross", "limit_reference"]
