#!/usr/bin/env python3
"""Write torchvision's ImageNet ResNet18 weights as safetensors for `essg-cache build --backbone`.

Run where PyTorch, torchvision and safetensors are installed and the weights can be had
(`torchvision.models.ResNet18_Weights.IMAGENET1K_V1`):

    python3 scripts/export_resnet18.py resnet18.safetensors

The parameter names are torchvision's (`conv1.weight`, `layer1.0.bn1.running_mean`, ...),
which are the names tch's `resnet18_no_final_layer` uses; the classifier `fc.*` is dropped.
"""
import sys

import torch
import torchvision
from safetensors.torch import save_file


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    model = torchvision.models.resnet18(weights=torchvision.models.ResNet18_Weights.IMAGENET1K_V1)
    state = {k: v.contiguous() for k, v in model.state_dict().items() if not k.startswith("fc.") and not k.endswith("num_batches_tracked")}
    save_file(state, sys.argv[1])
    print(f"wrote {len(state)} tensors to {sys.argv[1]}")


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    main()
