"""Train a trace-conditioned Diffusion Policy: ``python train.py suite=libero_goal trace=tokens preset=cpu``.

Groups: suite, policy, trace (none/tokens/raster/overlay), planner (optional), preset (smoke/cpu/paper).
``output_dir=RUN resume=true`` continues a run exactly (train.log goes there too); ``torchrun --nproc_per_node=N
train.py ...`` trains on N GPUs with torch DDP.
"""

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from tracepolicy.errors import report_user_errors
from tracepolicy.training.config import register_configs

register_configs()


@hydra.main(config_path="configs", config_name="train", version_base="1.3")
@report_user_errors  # a bad value or file: one line and exit status 2; a bug keeps its traceback
def main(cfg: DictConfig) -> None:
    import torch.distributed as dist

    from tracepolicy.training.loop import train

    run_dir = cfg.output_dir or HydraConfig.get().runtime.output_dir
    last = train(cfg, run_dir)
    if not dist.is_initialized() or dist.get_rank() == 0:
        print(f"checkpoint: {last}")
    if dist.is_initialized():
        dist.destroy_process_group()


if __name__ == "__main__":
    main()
