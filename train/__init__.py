"""Training residual layers with stable-baselines3 (runnable from a checkout).

``python -m train --config train/configs/trap_escape_ppo.toml`` trains; see
:mod:`train.cli`. ``python -m train.safety`` measures the safety property. This folder
is not installed (it uses only the public API of ``uav_subsume_env``).
"""
