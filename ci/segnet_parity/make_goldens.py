"""Golden files for heapscan-segnet's parity tests.

Builds two detectors with seeded random weights at a reduced width (a ResNet-50 trunk, blocks 3-4-6-3, at 1/16 of
the channels; FPN, heads and classes shrunk to match), runs them on a seeded synthetic 200x150 image on the CPU, and
saves the weights, the image and the intermediate outputs beside this script:

- torchvision_maskrcnn.pth: torchvision's own MaskRCNN class (its key layout, its test-time code);
- torchvision_r18_maskrcnn.pth: the same with a ResNet-18-style trunk (BasicBlocks, 2 per stage);
- mmdet_cascade.pth: a Cascade Mask R-CNN in mmdetection's key layout (`{"meta", "state_dict"}` as mmdetection
  saves), its test path (mmdetection 2.x CascadeRoIHead.simple_test: unrounded anchors, aligned RoIAlign with
  adaptive sampling, level mapping by finest_scale 56, class-agnostic cascade regression with per-stage target
  stds, logits averaged over the stages, masks averaged over the stages' mask heads, grid_sample paste-back)
  written here with torchvision ops;
- *_outputs.safetensors: the transformed input, C2-C5, P2-P6, the proposals, every box stage's RoIs, logits and
  deltas, the final boxes, scores, labels, 28x28 mask probabilities and pasted masks;
- tolerances.json: the tolerances the Rust tests apply (kept here, beside the data they judge).

Usage: make_goldens.sh (which makes the virtualenv), or python make_goldens.py OUT_DIR.
"""

import json
import math
import pathlib
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from PIL import Image
from safetensors.torch import save_file
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.backbone_utils import BackboneWithFPN
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.rpn import RPNHead
from torchvision.models.detection.transform import GeneralizedRCNNTransform
from torchvision.models.resnet import BasicBlock, Bottleneck
from torchvision.ops import FrozenBatchNorm2d, batched_nms, roi_align

STEM = 8
PLANES = (4, 8, 16, 32)
DEPTHS = (3, 4, 6, 3)
BASIC_PLANES = (8, 16, 32, 64)  # the ResNet-18 variant: BasicBlocks, 2 per stage
FPN_CHANNELS = 16
REPRESENTATION = 64
CLASSES = 3  # foreground classes
IMAGE_W, IMAGE_H = 200, 150
MIN_SIZE, MAX_SIZE = 192, 1000  # resizes 150x200 to 192x256
MEAN, STD = [0.485, 0.456, 0.406], [0.229, 0.224, 0.225]
PASTED_KEPT = 4  # pasted soft masks saved (the first, highest-scoring ones)

TOLERANCES = {
    "_comment": "Max deviations the Rust parity tests allow against these goldens (f32 on both sides); about ten "
    "times the largest deviation seen on an x86-64 CPU with candle 0.11 against torch 2.15 / torchvision 0.29.",
    "input_abs": 5e-6,
    "feature_rel": 1e-5,
    "proposal_px": 1e-3,
    "proposal_match_fraction": 0.99,
    "logit_abs": 5e-5,
    "delta_abs": 1e-6,
    "box_px": 1e-3,
    "score_abs": 1e-5,
    "mask_prob_abs": 5e-6,
    "pasted_abs": 5e-6,
    "detection_match_fraction": 0.97,
}


class SmallResNet(nn.Module):
    """torchvision's ResNet layout (conv1, bn1, relu, maxpool, layer1-4 of Bottlenecks, or of BasicBlocks as in
    ResNet-18 when `basic`) at a reduced width."""

    def __init__(self, basic=False):
        super().__init__()
        if basic:
            self._basic_layers()
            return
        self.conv1 = nn.Conv2d(3, STEM, 7, 2, 3, bias=False)
        self.bn1 = FrozenBatchNorm2d(STEM)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        inplanes = STEM
        for i, (planes, depth) in enumerate(zip(PLANES, DEPTHS)):
            blocks = []
            for b in range(depth):
                stride = (1 if i == 0 else 2) if b == 0 else 1
                down = None
                if b == 0:
                    down = nn.Sequential(
                        nn.Conv2d(inplanes, planes * 4, 1, stride, bias=False), FrozenBatchNorm2d(planes * 4)
                    )
                blocks.append(Bottleneck(inplanes, planes, stride, down, norm_layer=FrozenBatchNorm2d))
                inplanes = planes * 4
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))

    def _basic_layers(self):
        self.conv1 = nn.Conv2d(3, STEM, 7, 2, 3, bias=False)
        self.bn1 = FrozenBatchNorm2d(STEM)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        inplanes = STEM
        for i, planes in enumerate(BASIC_PLANES):
            blocks = []
            for b in range(2):
                stride = (1 if i == 0 else 2) if b == 0 else 1
                down = None
                if stride != 1 or inplanes != planes:
                    down = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), FrozenBatchNorm2d(planes))
                blocks.append(BasicBlock(inplanes, planes, stride, down, norm_layer=FrozenBatchNorm2d))
                inplanes = planes
            setattr(self, f"layer{i + 1}", nn.Sequential(*blocks))

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        out = []
        for i in range(4):
            x = getattr(self, f"layer{i + 1}")(x)
            out.append(x)
        return out


def randomise(model, gen):
    """Seeded weights that keep activations of order one through the untrained network: convolutions and linear
    layers N(0, 1/fan_in), frozen BN with non-trivial statistics and a small scale on each block's last BN (so the
    residual sum does not grow stage after stage), regression outputs 10x smaller (moderate deltas), classifier
    outputs 8x larger."""
    basic_ends = {f"{n}.bn2" for n, m in model.named_modules() if isinstance(m, BasicBlock)}
    for name, m in model.named_modules():
        if isinstance(m, FrozenBatchNorm2d):
            n = m.weight.shape[0]
            last = name.endswith("bn3") or name.endswith("downsample.1") or name in basic_ends
            m.weight.copy_((torch.rand(n, generator=gen) * 0.2 + 0.1) if last else (torch.rand(n, generator=gen) + 0.5))
            m.bias.copy_(torch.randn(n, generator=gen) * 0.1)
            m.running_mean.copy_(torch.randn(n, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(n, generator=gen) * 1.5 + 0.5)
        elif isinstance(m, (nn.Conv2d, nn.Linear, nn.ConvTranspose2d)):
            w = m.weight
            fan_in = w[0].numel() if not isinstance(m, nn.ConvTranspose2d) else w.shape[0] * w.shape[2] * w.shape[3] / 4
            gain = 0.1 if any(k in name for k in ("bbox_pred", "rpn_reg", "fc_reg")) else 1.0
            if any(k in name for k in ("cls_logits", "rpn_cls", "cls_score", "fc_cls", "mask_fcn_logits", "conv_logits")):
                gain = 8.0  # spread scores apart, so that ranking is not decided by rounding
            w.copy_(torch.randn(w.shape, generator=gen) * gain / math.sqrt(fan_in))
            if m.bias is not None:
                m.bias.copy_(torch.randn(m.bias.shape, generator=gen) * 0.1 * gain)


def synthetic_image(seed):
    """A smooth background with coloured ellipses and mild noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:IMAGE_H, 0:IMAGE_W].astype(np.float32)
    img = np.stack([0.3 + 0.2 * xx / IMAGE_W, 0.35 + 0.1 * yy / IMAGE_H, 0.4 * np.ones_like(xx)], -1)
    for _ in range(7):
        cx, cy = rng.uniform(20, IMAGE_W - 20), rng.uniform(20, IMAGE_H - 20)
        ax, ay = rng.uniform(8, 40), rng.uniform(8, 30)
        inside = ((xx - cx) / ax) ** 2 + ((yy - cy) / ay) ** 2 <= 1
        img[inside] = rng.uniform(0, 1, 3)
    img += rng.normal(0, 0.02, img.shape)
    return (np.clip(img, 0, 1) * 255).round().astype(np.uint8)


# ---------------------------------------------------------------- torchvision Mask R-CNN


def torchvision_model(gen, basic=False):
    channels = list(BASIC_PLANES) if basic else [p * 4 for p in PLANES]
    backbone = BackboneWithFPN(
        SmallResNet(basic), {f"layer{i + 1}": str(i) for i in range(4)}, channels, FPN_CHANNELS
    )
    model = MaskRCNN(
        backbone,
        num_classes=None,
        min_size=MIN_SIZE,
        max_size=MAX_SIZE,
        image_mean=MEAN,
        image_std=STD,
        rpn_head=RPNHead(FPN_CHANNELS, 3),
        box_head=TwoMLPHead(FPN_CHANNELS * 7 * 7, REPRESENTATION),
        box_predictor=FastRCNNPredictor(REPRESENTATION, CLASSES + 1),
        mask_head=MaskRCNNHeads(FPN_CHANNELS, [FPN_CHANNELS] * 4, 1),
        mask_predictor=MaskRCNNPredictor(FPN_CHANNELS, FPN_CHANNELS, CLASSES + 1),
    )
    with torch.no_grad():
        randomise(model, gen)
    return model.eval()


def run_torchvision(model, img):
    out = {}
    with torch.no_grad():
        images, _ = model.transform([img])
        out["input"] = images.tensors[0]
        body = model.backbone.body(images.tensors)
        for i, c in enumerate(body.values()):
            out[f"c{i + 2}"] = c[0]
        fpn = model.backbone.fpn(body)
        for i, p in enumerate(fpn.values()):
            out[f"p{i + 2}"] = p[0]
        proposals, _ = model.rpn(images, fpn)
        out["proposals"] = proposals[0]
        pooled = model.roi_heads.box_roi_pool(fpn, proposals, images.image_sizes)
        logits, deltas = model.roi_heads.box_predictor(model.roi_heads.box_head(pooled))
        out["stage0_rois"], out["stage0_logits"], out["stage0_deltas"] = proposals[0], logits, deltas
        dets, _ = model.roi_heads(fpn, proposals, images.image_sizes)
        out["det_boxes_resized"] = dets[0]["boxes"].clone()
        labels = dets[0]["labels"]
        out["mask_probs"] = dets[0]["masks"][:, 0].clone()
        final = model.transform.postprocess(dets, images.image_sizes, [(IMAGE_H, IMAGE_W)])[0]
        whole = model([img])[0]
        assert torch.equal(whole["boxes"], final["boxes"]), "the staged run must equal the model's forward"
        out["det_boxes"] = final["boxes"]
        out["det_scores"] = final["scores"]
        out["det_labels"] = (labels - 1).to(torch.int64)  # 0-based foreground class
        out["pasted"] = final["masks"][:PASTED_KEPT, 0]
        out["image_sizes"] = torch.tensor(
            [IMAGE_H, IMAGE_W, *images.image_sizes[0], *images.tensors.shape[-2:]], dtype=torch.int64
        )
    return out


# ---------------------------------------------------------------- mmdetection-layout Cascade Mask R-CNN

CASCADE_STDS = [[0.1, 0.1, 0.2, 0.2], [0.05, 0.05, 0.1, 0.1], [0.033, 0.033, 0.067, 0.067]]


class ConvModule(nn.Module):
    def __init__(self, cin, cout, k, p):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, padding=p)


class Neck(nn.Module):
    def __init__(self):
        super().__init__()
        self.lateral_convs = nn.ModuleList([ConvModule(p * 4, FPN_CHANNELS, 1, 0) for p in PLANES])
        self.fpn_convs = nn.ModuleList([ConvModule(FPN_CHANNELS, FPN_CHANNELS, 3, 1) for _ in PLANES])

    def forward(self, cs):
        lat = [m.conv(c) for m, c in zip(self.lateral_convs, cs)]
        for i in range(len(lat) - 1, 0, -1):
            lat[i - 1] = lat[i - 1] + F.interpolate(lat[i], size=lat[i - 1].shape[2:], mode="nearest")
        outs = [m.conv(x) for m, x in zip(self.fpn_convs, lat)]
        outs.append(F.max_pool2d(outs[-1], 1, stride=2))
        return outs


class RpnHeadMm(nn.Module):
    def __init__(self):
        super().__init__()
        self.rpn_conv = nn.Conv2d(FPN_CHANNELS, FPN_CHANNELS, 3, padding=1)
        self.rpn_cls = nn.Conv2d(FPN_CHANNELS, 3, 1)
        self.rpn_reg = nn.Conv2d(FPN_CHANNELS, 12, 1)


class BBoxHead(nn.Module):
    def __init__(self):
        super().__init__()
        self.shared_fcs = nn.ModuleList(
            [nn.Linear(FPN_CHANNELS * 49, REPRESENTATION), nn.Linear(REPRESENTATION, REPRESENTATION)]
        )
        self.fc_cls = nn.Linear(REPRESENTATION, CLASSES + 1)
        self.fc_reg = nn.Linear(REPRESENTATION, 4)

    def forward(self, x):
        x = x.flatten(1)
        for fc in self.shared_fcs:
            x = F.relu(fc(x))
        return self.fc_cls(x), self.fc_reg(x)


class MaskHeadMm(nn.Module):
    def __init__(self):
        super().__init__()
        self.convs = nn.ModuleList([ConvModule(FPN_CHANNELS, FPN_CHANNELS, 3, 1) for _ in range(4)])
        self.upsample = nn.ConvTranspose2d(FPN_CHANNELS, FPN_CHANNELS, 2, 2)
        self.conv_logits = nn.Conv2d(FPN_CHANNELS, CLASSES, 1)

    def forward(self, x):
        for c in self.convs:
            x = F.relu(c.conv(x))
        return self.conv_logits(F.relu(self.upsample(x)))


class RoIHead(nn.Module):
    def __init__(self):
        super().__init__()
        self.bbox_head = nn.ModuleList([BBoxHead() for _ in range(3)])
        self.mask_head = nn.ModuleList([MaskHeadMm() for _ in range(3)])


class CascadeMm(nn.Module):
    def __init__(self):
        super().__init__()
        self.backbone = SmallResNet()
        self.neck = Neck()
        self.rpn_head = RpnHeadMm()
        self.roi_head = RoIHead()


def mm_anchors(level, fh, fw):
    stride = 4 * 2**level
    ratios = torch.tensor([0.5, 1.0, 2.0])
    scales = torch.tensor([8.0])
    h_ratios = torch.sqrt(ratios)
    w_ratios = 1 / h_ratios
    ws = (stride * w_ratios[:, None] * scales[None, :]).view(-1)
    hs = (stride * h_ratios[:, None] * scales[None, :]).view(-1)
    base = torch.stack([-0.5 * ws, -0.5 * hs, 0.5 * ws, 0.5 * hs], dim=-1)
    sx = torch.arange(0, fw) * stride
    sy = torch.arange(0, fh) * stride
    yy, xx = torch.meshgrid(sy, sx, indexing="ij")
    shifts = torch.stack([xx.reshape(-1), yy.reshape(-1), xx.reshape(-1), yy.reshape(-1)], dim=-1).float()
    return (base[None, :, :] + shifts[:, None, :]).reshape(-1, 4)


def mm_decode(rois, deltas, stds, max_shape):
    d = deltas * torch.tensor(stds)
    dx, dy, dw, dh = d.unbind(1)
    max_ratio = abs(math.log(16 / 1000))
    dw = dw.clamp(min=-max_ratio, max=max_ratio)
    dh = dh.clamp(min=-max_ratio, max=max_ratio)
    px = (rois[:, 0] + rois[:, 2]) * 0.5
    py = (rois[:, 1] + rois[:, 3]) * 0.5
    pw = rois[:, 2] - rois[:, 0]
    ph = rois[:, 3] - rois[:, 1]
    gw = pw * dw.exp()
    gh = ph * dh.exp()
    gx = px + pw * dx
    gy = py + ph * dy
    h, w = max_shape
    x1 = (gx - gw * 0.5).clamp(0, w)
    y1 = (gy - gh * 0.5).clamp(0, h)
    x2 = (gx + gw * 0.5).clamp(0, w)
    y2 = (gy + gh * 0.5).clamp(0, h)
    return torch.stack([x1, y1, x2, y2], dim=-1)


def mm_pool(feats, rois, size):
    scale = torch.sqrt((rois[:, 2] - rois[:, 0]) * (rois[:, 3] - rois[:, 1]))
    lvl = torch.floor(torch.log2(scale / 56 + 1e-6)).clamp(min=0, max=3).long()
    out = rois.new_zeros((rois.shape[0], feats[0].shape[1], size, size))
    for level in range(4):
        idx = torch.nonzero(lvl == level).flatten()
        if idx.numel() > 0:
            out[idx] = roi_align(
                feats[level], [rois[idx]], size, spatial_scale=1 / (4 * 2**level), sampling_ratio=0, aligned=True
            )
    return out


def mm_paste(prob, box, h, w):
    x0, y0, x1, y1 = box
    img_y = torch.arange(0, h, dtype=torch.float32) + 0.5
    img_x = torch.arange(0, w, dtype=torch.float32) + 0.5
    img_y = (img_y - y0) / (y1 - y0) * 2 - 1
    img_x = (img_x - x0) / (x1 - x0) * 2 - 1
    gx = img_x[None, :].expand(h, w)
    gy = img_y[:, None].expand(h, w)
    grid = torch.stack([gx, gy], dim=-1)[None]
    return F.grid_sample(prob[None, None], grid, align_corners=False)[0, 0]


def run_cascade(model, img):
    transform = GeneralizedRCNNTransform(MIN_SIZE, MAX_SIZE, MEAN, STD)
    out = {}
    with torch.no_grad():
        images, _ = transform([img])
        x = images.tensors
        rh, rw = images.image_sizes[0]
        out["input"] = x[0]
        cs = model.backbone(x)
        for i, c in enumerate(cs):
            out[f"c{i + 2}"] = c[0]
        ps = model.neck(cs)
        for i, p in enumerate(ps):
            out[f"p{i + 2}"] = p[0]
        head = model.rpn_head
        all_scores, all_anchors, all_deltas, all_levels = [], [], [], []
        for level, p in enumerate(ps):
            t = F.relu(head.rpn_conv(p))
            scores = head.rpn_cls(t).permute(0, 2, 3, 1).reshape(-1).sigmoid()
            deltas = head.rpn_reg(t).permute(0, 2, 3, 1).reshape(-1, 4)
            anchors = mm_anchors(level, p.shape[2], p.shape[3])
            if scores.shape[0] > 1000:
                ranked, idx = scores.sort(descending=True)
                scores, deltas, anchors = ranked[:1000], deltas[idx[:1000]], anchors[idx[:1000]]
            all_scores.append(scores)
            all_anchors.append(anchors)
            all_deltas.append(deltas)
            all_levels.append(torch.full_like(scores, level, dtype=torch.int64))
        scores = torch.cat(all_scores)
        props = mm_decode(torch.cat(all_anchors), torch.cat(all_deltas), [1.0] * 4, (rh, rw))
        levels = torch.cat(all_levels)
        valid = ((props[:, 2] - props[:, 0]) > 0) & ((props[:, 3] - props[:, 1]) > 0)
        props, scores, levels = props[valid], scores[valid], levels[valid]
        keep = batched_nms(props, scores, levels, 0.7)[:1000]
        rois = props[keep]
        out["proposals"] = rois
        feats = ps[:4]
        ms_scores = []
        for s in range(3):
            logits, deltas = model.roi_head.bbox_head[s](mm_pool(feats, rois, 7))
            out[f"stage{s}_rois"], out[f"stage{s}_logits"], out[f"stage{s}_deltas"] = rois, logits, deltas
            ms_scores.append(logits)
            if s < 2:
                rois = mm_decode(rois, deltas, CASCADE_STDS[s], (rh, rw))
        cls = sum(ms_scores) / float(len(ms_scores))
        probs = F.softmax(cls, dim=-1)
        boxes = mm_decode(rois, deltas, CASCADE_STDS[2], (rh, rw))
        scale_factor = torch.tensor([rw / IMAGE_W, rh / IMAGE_H] * 2, dtype=torch.float32)
        boxes = boxes / scale_factor
        k = boxes.shape[0]
        cand_boxes = boxes[:, None, :].expand(k, CLASSES, 4).reshape(-1, 4)
        cand_scores = probs[:, :-1].reshape(-1)
        cand_labels = torch.arange(CLASSES).repeat(k)
        valid = cand_scores > 0.05
        cand_boxes, cand_scores, cand_labels = cand_boxes[valid], cand_scores[valid], cand_labels[valid]
        keep = batched_nms(cand_boxes, cand_scores, cand_labels, 0.5)[:100]
        det_boxes, det_scores, det_labels = cand_boxes[keep], cand_scores[keep], cand_labels[keep]
        out["det_boxes"], out["det_scores"], out["det_labels"] = det_boxes, det_scores, det_labels
        resized = det_boxes * scale_factor
        out["det_boxes_resized"] = resized
        pooled = mm_pool(feats, resized, 14)
        masks = sum(model.roi_head.mask_head[s](pooled).sigmoid() for s in range(3)) / 3.0
        out["mask_probs"] = masks[torch.arange(masks.shape[0]), det_labels]
        out["pasted"] = torch.stack(
            [mm_paste(out["mask_probs"][i], det_boxes[i], IMAGE_H, IMAGE_W) for i in range(min(PASTED_KEPT, k))]
        )
        out["image_sizes"] = torch.tensor([IMAGE_H, IMAGE_W, rh, rw, *x.shape[-2:]], dtype=torch.int64)
    return out


def save(out, path):
    save_file({k: v.clone().contiguous() for k, v in out.items()}, str(path))
    print(f"{path.name}: " + ", ".join(f"{k} {tuple(v.shape)}" for k, v in out.items()))


def main():
    target = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else pathlib.Path(__file__).parent / "goldens")
    target.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    pixels = synthetic_image(7)
    Image.fromarray(pixels).save(target / "image.png")
    img = torch.from_numpy(pixels).permute(2, 0, 1).float() / 255.0

    tv = torchvision_model(torch.Generator().manual_seed(1))
    torch.save(tv.state_dict(), target / "torchvision_maskrcnn.pth")
    tv_out = run_torchvision(tv, img)
    save(tv_out, target / "torchvision_outputs.safetensors")

    cascade = CascadeMm()
    with torch.no_grad():
        randomise(cascade, torch.Generator().manual_seed(2))
    cascade.eval()
    meta = {"note": "random weights, mmdetection key layout", "CLASSES": ("egg", "rice", "fish")}
    torch.save({"meta": meta, "state_dict": cascade.state_dict()}, target / "mmdet_cascade.pth")
    save(run_cascade(cascade, img), target / "cascade_outputs.safetensors")

    # ResNet-18 layout (BasicBlocks): weights, features and the final detections only, to keep the goldens small.
    r18 = torchvision_model(torch.Generator().manual_seed(4), basic=True)
    torch.save(r18.state_dict(), target / "torchvision_r18_maskrcnn.pth")
    r18_out = run_torchvision(r18, img)
    keep = ["input", "c2", "c3", "c4", "c5", "p2", "p3", "p4", "p5", "p6", "det_boxes", "det_scores", "det_labels",
            "image_sizes"]
    save({k: r18_out[k] for k in keep}, target / "torchvision_r18_outputs.safetensors")

    (target / "tolerances.json").write_text(json.dumps(TOLERANCES, indent=2) + "\n")
    print(f"torch {torch.__version__}; detections: torchvision {len(tv_out['det_scores'])}")


if __name__ == "__main__":
    main()
