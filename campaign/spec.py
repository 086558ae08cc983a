"""A campaign's spec: the map, scenario, distributions, engine and sensors every worker needs.

``build_spec(dataset, scenario, distribution)`` is what ``calib campaign``
wires from its arguments; scripts (``bench/campaign_*.py``) call it with a
map loaded by :func:`codegen.sidecar.load_sidecar`.
"""

from __future__ import annotations

import dataclasses

__all__ = ["build_spec"]


def build_spec(dataset, scenario, distribution=None, engine="python", precision="float", sensors=None):
    """The :class:`~campaign.chunk.CampaignSpec` of a campaign.

    Parameters
    ----------
    dataset : MapDataset
        The map; one swept in this process (no ``hash``) is given the content
        hash a sidecar would carry, which identifies it in the campaign key.
    scenario : Scenario
    distribution : path, optional
        Parameter distributions YAML (default: the config's verification box).
    engine : {"python", "c"}
    precision : {"float", "double"}
    sensors : str, optional
        A ``--sensors`` value (:func:`calib.sensor_config.sensors_option`;
        default: the map config's ``sensors`` section).

    Raises
    ------
    CalibError
        Bad distribution or sensors file, one line each.
    """
    import numpy as np

    from calib.design import design_point
    from calib.sensor_config import sensors_option
    from campaign.chunk import CampaignSpec
    from campaign.distributions import load_distributions

    if dataset.hash is None:
        from codegen.serialize import content_hash, to_plain

        dataset = dataclasses.replace(dataset, hash=content_hash(to_plain(dataset.as_dict())))
    config = dataset.config
    dists = load_distributions(distribution, config, scenario)
    m0, i0 = dists.nominal_mass, dists.nominal_gear_ratio
    hz = float(design_point(config, np.clip(m0, *config.grid.mass_values()[[0, -1]]),
                            np.clip(i0, *config.grid.gear_values()[[0, -1]])).shuffle_hz)
    chosen = sensors_option(sensors, config.sensors)
    return CampaignSpec(config=config, dataset=dataset, scenario=scenario, distributions=dists, engine=engine,
                        precision=precision, shuffle_hz=hz, sensors=None if chosen.ideal else chosen)
