# Embodied-R1-3B served by an OpenAI-compatible server: `vllm serve IffYuan/Embodied-R1-3B-v1`.
_target_: tracepolicy.planners.embodied_r1.EmbodiedR1Planner
backend: http                  # or `transformers` (optional extra, in-process)
base_url: http://127.0.0.1:8000/v1
model: IffYuan/Embodied-R1-3B-v1
vlm_size: 504                  # the image we send, a multiple of 28; min_pixels = max_pixels = 504*504
max_tokens: 2048               # it thinks before answering
repetition_penalty: 1.05       # greedy decoding (temperature 0), as the public inference code
timeout_s: 120.0
max_retries: 2
max_concurrency: 8             # parallel requests (one per env of a vector env)
