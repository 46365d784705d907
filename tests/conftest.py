import os

import torch

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
torch.set_num_threads(1)
