"""Shared fixtures: envs are built once per session (building and compiling is the slow part)."""

import pytest

import jaxnav


@pytest.fixture(scope="session")
def env():
    return jaxnav.make_env()


@pytest.fixture(scope="session")
def quiet_env():
    """The paper env with every noise source off."""
    return jaxnav.make_env(
        lidar_noise=0.0, depth_noise_2m=0.0, detector=jaxnav.GaussianDetector(sigma_px=0.0)
    )
