"""Kept for the importers of ``benchmarks.sim_commission`` (fault tests, the soak):
commissioning the simulated cell from the world's truth lives in
:mod:`mocks.sim_commission`, shared with the controller's tests and bench_cell."""

from mocks.sim_commission import (FAST, add_truth_calibration, commission,  # noqa: F401
                                  commission_config, commission_dp, commission_drip,
                                  config_text, fast_cfg, teach_dp, teach_drip_model,
                                  truth_calibration, write_config)
