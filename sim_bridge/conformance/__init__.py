"""The PX4 comparison harness (differential behaviour probe): the same scripted MAVLink probes against
real PX4 SITL and the emulator.

Each probe *group* runs on a freshly booted vehicle (PX4 latches its first client per link for
the rest of a boot, so groups never share an instance) through
:class:`~sim_bridge.conformance.probe_client.ProbeClient` sockets on the vehicle's API link
(14580+i) and GCS link (18570+i), and returns an observation record ``{item: value}`` of JSON
values: ACK result lists, modes, status texts, parameter facts, stream-rate bands, timing bands.
Values are normalised (:func:`~sim_bridge.conformance.session.rate_band`,
:func:`~sim_bridge.conformance.session.time_band`, rounded numbers) so that two runs of the same
autopilot agree; items that two PX4 runs disagree on are recorded as unstable and left out of the
comparison.

``tools/px4_reference.py`` runs every group on PX4 (twice) and writes ``data/px4_reference.json``
(package data, beside this file); ``tools/px4_diff.py`` runs them on the emulator and prints the
item-by-item comparison; ``tests/integration/test_px4_conformance.py`` asserts the agreement.

Modules:

* :mod:`~sim_bridge.conformance.session` — the target autopilot, its probe sockets, rate / time bands;
* :mod:`~sim_bridge.conformance.probe_client` — the MAVLink client a probe talks through;
* :mod:`~sim_bridge.conformance.probes_link` — groups ``streams``, ``identity``, ``commands``;
* :mod:`~sim_bridge.conformance.probes_params` — groups ``params``, ``mission``;
* :mod:`~sim_bridge.conformance.probes_flight` — group ``flight``;
* :mod:`~sim_bridge.conformance.groups` — running the groups on the emulator or on PX4 SITL;
* :mod:`~sim_bridge.conformance.reference` — the recorded reference (``data/``) and the comparison;
* :mod:`~sim_bridge.conformance.steps` — step-response calibration (``data/px4_step_responses.json``);
* :mod:`~sim_bridge.conformance.replay` — the recorded calibration flights through the vehicle model, offline.

Only tools and tests use this package; the emulator core does not import it.
"""
