"""Settings of the pose filter; each field's description is its node parameter's."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ipin_loc_nodes.core.fusion.floor import FloorConfig
from ipin_loc_nodes.core.settings import setting

DIM_Z = 2  # a WiFi fix measures (x, y)


@dataclass(frozen=True)
class FusionConfig:
    """Filter settings; each field's description is its node parameter's documentation."""

    output_period_s: float = setting(0.5, 'Spacing of the output grid t0 + k * period (s).')
    initial_sigma_m: float = setting(
        0.5, 'Standard deviation of the initial pose, the first landmark (m).')
    process_noise_per_m: float = setting(
        0.05, 'Variance added per metre walked, per axis (m^2/m).')
    process_noise_per_s: float = setting(
        0.005, 'Variance added per second, per axis, walking or not (m^2/s).')
    use_odom_covariance: bool = setting(
        True, 'Also add the growth of the PDR cumulative covariance to Q.')
    wifi_cov_scale: float = setting(1.0, 'R = wifi_cov_scale * WiFi fix covariance.')
    wifi_min_sigma_m: float = setting(
        1.0, 'Lower bound on the standard deviations of R (m): no fix is trusted to cm.')
    gate_probability: float = setting(
        0.999, 'Mahalanobis gate: a fix beyond the chi-square quantile (2 dof) at this '
        'probability is rejected (0.999: d^2 > 13.8).')
    max_consecutive_gated: int = setting(
        3, 'After this many rejected fixes in a row the next one is applied anyway, with P '
        'inflated by the innovation, so a filter that drifted away comes back (0: never).')
    wifi_same_floor_only: bool = setting(
        True, "A WiFi fix whose floor is not the filter's (barometric) floor updates only the "
        "floor vote, not the position: its x, y lie on another floor's paths (counted as "
        'wifi_other_floor); false: every fix updates the position.')
    heading_bias_sigma_deg: float = setting(
        0.0, 'Estimate a constant-ish PDR heading bias as a third state (an extended Kalman '
        'filter: each odom increment is rotated by it), with this initial standard deviation '
        '(deg); 0: position-only filter.')
    heading_bias_walk_deg: float = setting(
        0.5, 'Random walk of the heading bias, standard deviation per sqrt(second) (deg).')
    heading_map_weight: float = setting(
        1.0, "Share of the heading map's correction applied: each PDR increment is rotated by "
        'this times the PDR heading error learned at the current position from the training '
        'logs (core.fusion.heading_map; the magnetic disturbance of the AHRS yaw is the same '
        'on every walk through a place); 0: off. Only applies when the filter is given a map.')
    path_sigma_m: float = setting(
        3.0, 'Map-free path constraint: at each output the projection of the state onto the '
        'training paths (PathProjector) updates the filter as a measurement with this standard '
        'deviation per axis (m), so heading drift cannot carry the state off the walkable '
        'paths; 0: off. Only applies when the filter is given paths.')
    path_hold_m: float = setting(
        2.0, 'Let-go of the path constraint: up to this distance (m) from the nearest training '
        'position the constraint has its full weight; beyond it the weight falls smoothly '
        '(raised cosine) to 0 at path_release_m, where the state is likely on a route not '
        'walked in training and is left to the PDR and WiFi.')
    path_release_m: float = setting(
        5.0, 'Distance (m) from the nearest training position from which on the path '
        'constraint no longer applies (see path_hold_m); 0: no let-go.')
    wifi_coverage_scale: float = setting(
        0.0, 'A WiFi locator only answers with places on the training paths: where the state '
        'is d m from them (beyond path_hold_m, a route not walked in training), each fix gains '
        '(scale * (d - path_hold_m))^2 of variance per axis (m^2); 0 (the default): off, as it '
        'also keeps good fixes from pulling back a PDR that drifted off the paths. Only applies '
        'when the filter is given paths and path_sigma_m > 0.')
    pressure_delay_s: float = setting(
        0.5, 'The barometer is applied this late (s): a sample stamped t counts from '
        't + delay on. Longer than the longest gap between barometer samples, it lets the '
        'streaming fusion emit a pose as soon as its PDR step arrives instead of waiting for '
        'the next barometer sample to prove none is missing (the floor changes over seconds, '
        'so it costs nothing in accuracy); 0: no delay.')
    max_start_distance_m: float = setting(
        500.0, 'An initial pose farther than this from every training position of the model is '
        'refused (OutsideModelError): the log is of another building than the model, and every '
        'estimate would be as far off (m); 0: no check.')
    floor: FloorConfig = setting(FloorConfig(),
                                 'Barometric floor tracking and the z of each floor.')

    def __post_init__(self) -> None:
        if not self.output_period_s > 0:
            raise ValueError(f'output_period_s must be > 0, got {self.output_period_s}')
        if not 0.0 < self.gate_probability < 1.0:
            raise ValueError(f'gate_probability must be in (0, 1), got {self.gate_probability}')
        for name in ('initial_sigma_m', 'process_noise_per_m', 'process_noise_per_s',
                     'wifi_cov_scale', 'wifi_min_sigma_m', 'path_sigma_m',
                     'heading_bias_sigma_deg', 'heading_bias_walk_deg', 'heading_map_weight',
                     'pressure_delay_s', 'max_start_distance_m', 'path_hold_m',
                     'path_release_m', 'wifi_coverage_scale'):
            if not getattr(self, name) >= 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        if self.path_release_m and not self.path_release_m > self.path_hold_m:
            raise ValueError('path_release_m must be above path_hold_m (or 0: no let-go), got '
                             f'{self.path_release_m} <= {self.path_hold_m}')
        if self.max_consecutive_gated < 0:
            raise ValueError('max_consecutive_gated must be >= 0')

    @property
    def gate_chi2(self) -> float:
        """The chi-square quantile of gate_probability for DIM_Z = 2 degrees of freedom, in
        closed form (the 2-dof chi-square is an exponential of mean 2): -2 ln(1 - p)."""
        return -2.0 * math.log1p(-self.gate_probability)
