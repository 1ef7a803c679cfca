"""The florence2_sam2 segmentation backend through its whole code path, on tiny models built here.

Marked ``models`` (run with ``-m models``; they need torch and transformers): a few-layer Florence-2
with a 1,000-location-token vocabulary built offline with ``tokenizers``, and a small SAM2, both
randomly initialised, saved with ``save_pretrained`` and loaded back by the backend from the
folder, like real weights. A random decoder writes nothing parseable, so the Florence-2 decoder is
set by hand (its attention and MLP outputs zeroed, its output head mapping each token to the next)
to answer one known ``cup`` box: then the box's scaling to pixels, SAM2's box prompt, the filters
and the Detection are checked against known values. SAM2's masks stay random: only their
containment in the boxes, types and shapes are asserted.

Unmarked tests need no torch (the config section).
"""
import numpy as np
import pytest

from perception.frame import Frame, intrinsic_matrix
from perception.segmentation import SEGMENTERS, Florence2Sam2Config, SegmentationConfig
from perception.types import Detection

H, W = 48, 64
#: the answer the crafted Florence-2 gives: "cup" and its box in Florence-2's 1000 location bins
ANSWER_BINS = (250, 200, 700, 750)
WORKSPACE = np.array([[-0.5, -0.5, -0.01], [0.5, 0.5, 0.4]])


def test_config_section_defaults_and_choice():
    cfg = SegmentationConfig(backend="florence2_sam2")
    assert SEGMENTERS[cfg.backend].__module__ == "perception.segmentation.florence2_sam2"
    assert cfg.florence2_sam2.florence_model == "florence-community/Florence-2-base"
    assert cfg.florence2_sam2.sam2_model == "facebook/sam2.1-hiera-tiny"
    assert cfg.florence2_sam2.allow_download is False
    with pytest.raises(TypeError, match="Florence2Sam2Config"):
        SEGMENTERS["florence2_sam2"](scene_frame(), "", {"task": "od"}, workspace=WORKSPACE)


def scene_frame(depth_in_box: float = 0.9) -> Frame:
    """A camera 1 m above a grey table (world z = 0) looking straight down at a 10 cm high red
    block (u 20..40, v 12..32), depth 1 m on the table."""
    rgb = np.full((H, W, 3), 120, np.uint8)
    depth = np.full((H, W), 1.0, np.float32)
    rgb[12:32, 20:40] = (200, 30, 30)
    depth[12:32, 20:40] = depth_in_box
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera x = world x, y down = world -y, z forward = world -z
    T[2, 3] = 1.0
    return Frame(rgb, depth, intrinsic_matrix(60.0, 60.0, W / 2, H / 2), T)


# --------------------------------------------------------------------------- tiny models
@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """Folders of a tiny Florence-2 (model, tokenizer, processor) and a tiny SAM2 (model,
    preprocessor_config.json), saved with save_pretrained."""
    torch = pytest.importorskip("torch")
    transformers = pytest.importorskip("transformers")
    tokenizers = pytest.importorskip("tokenizers")
    root = tmp_path_factory.mktemp("weights")
    torch.manual_seed(0)
    florence = root / "florence-tiny"
    _tiny_florence(torch, transformers, tokenizers)(florence)
    sam2 = root / "sam2-tiny"
    _tiny_sam2(torch, transformers, sam2)
    return florence, sam2


def _tiny_florence(torch, transformers, tokenizers):
    words = ["<s>", "<pad>", "</s>", "<unk>"]
    words += "locate the objects with category name in image . phrases caption : cup red".split()
    words += [f"<loc_{i}>" for i in range(1000)] + ["<image>"]
    vocab = {w: i for i, w in enumerate(words)}
    tk = tokenizers.Tokenizer(tokenizers.models.WordLevel(vocab, unk_token="<unk>"))
    tk.pre_tokenizer = tokenizers.pre_tokenizers.Whitespace()
    tk.decoder = tokenizers.decoders.Fuse()
    tokenizer = transformers.PreTrainedTokenizerFast(
        tokenizer_object=tk, bos_token="<s>", eos_token="</s>", pad_token="<pad>", unk_token="<unk>",
        extra_special_tokens={"image_token": "<image>"})
    # a 32 x 32 input through strides 4 and 2: 4 x 4 visual tokens and one pooled token
    image_processor = transformers.CLIPImageProcessorPil(
        size={"height": 32, "width": 32}, crop_size={"height": 32, "width": 32}, do_center_crop=False,
        image_seq_length=17)
    processor = transformers.Florence2Processor(
        image_processor=image_processor, tokenizer=tokenizer,
        post_processor_config={"description_with_bboxes": {}, "phrase_grounding": {}, "pure_text": {}})
    config = transformers.Florence2Config(
        text_config=dict(model_type="bart", vocab_size=len(words), max_position_embeddings=64, d_model=16,
                         encoder_layers=1, decoder_layers=1, encoder_ffn_dim=16, decoder_ffn_dim=16,
                         encoder_attention_heads=1, decoder_attention_heads=1, eos_token_id=2, bos_token_id=0,
                         pad_token_id=1, decoder_start_token_id=2, forced_eos_token_id=2, tie_word_embeddings=False),
        vision_config=dict(depths=[1, 1], patch_size=[7, 3], patch_stride=[4, 2], patch_padding=[3, 1],
                           patch_prenorm=[False, True], embed_dim=[16, 16], num_heads=[1, 1], num_groups=[1, 1],
                           window_size=2, projection_dim=16, max_position_embeddings=8),
        image_token_id=vocab["<image>"], tie_word_embeddings=False)
    model = transformers.Florence2ForConditionalGeneration(config).eval()
    chain = ["</s>", "<s>", "cup"] + [f"<loc_{b}>" for b in ANSWER_BINS] + ["</s>"]
    _answer(torch, model, [vocab[w] for w in chain])

    def save(folder):
        model.save_pretrained(folder)
        processor.save_pretrained(folder)
    return save


def _answer(torch, model, chain: list[int]) -> None:
    """Make the decoder answer ``chain`` whatever the image: attention and MLP outputs zeroed (the
    hidden state is the layer-normed embedding of the last token), token i's embedding a distinct
    axis, the output head's row for token i + 1 that embedding's normalised direction."""
    lm = model.model.language_model
    dec = lm.decoder
    with torch.no_grad():
        for layer in dec.layers:
            for lin in (layer.self_attn.out_proj, layer.encoder_attn.out_proj, layer.fc2):
                lin.weight.zero_()
                lin.bias.zero_()
        dec.embed_positions.weight.zero_()
        emb = dec.embed_tokens.weight
        head = model.lm_head.weight
        head.zero_()
        if getattr(model, "final_logits_bias", None) is not None:
            model.final_logits_bias.zero_()
        d = emb.shape[1]
        for axis, (tok, nxt) in enumerate(zip(chain[:-1], chain[1:])):
            emb[tok] = 0.0
            emb[tok, axis] = 4.0
            h = torch.nn.functional.layer_norm(emb[tok], (d,))
            head[nxt] = 10.0 * h / h.norm()


def _tiny_sam2(torch, transformers, folder) -> None:
    backbone = transformers.Sam2HieraDetConfig(
        hidden_size=12, num_channels=3, image_size=128, patch_stride=4, patch_kernel_size=7, patch_padding=3,
        blocks_per_stage=[1, 1, 1, 1], embed_dim_per_stage=[12, 24, 48, 96],
        num_attention_heads_per_stage=[1, 1, 1, 1])
    vision = transformers.Sam2VisionConfig(backbone_config=backbone, backbone_channel_list=[96, 48, 24, 12],
                                           backbone_feature_sizes=[[32, 32], [16, 16], [8, 8]], fpn_hidden_size=32)
    prompt = transformers.Sam2PromptEncoderConfig(image_size=128, patch_size=16, mask_input_channels=8,
                                                  hidden_size=32, num_point_embeddings=4)
    decoder = transformers.Sam2MaskDecoderConfig(hidden_size=32, hidden_act="relu", mlp_dim=64, num_hidden_layers=2,
                                                 num_attention_heads=4, attention_downsample_rate=2,
                                                 num_multimask_outputs=3, iou_head_depth=3, iou_head_hidden_dim=32)
    config = transformers.Sam2Config(vision_config=vision, prompt_encoder_config=prompt, mask_decoder_config=decoder)
    model = transformers.Sam2Model(config).eval()
    model.save_pretrained(folder)
    # the image processor's settings as a checkpoint has them (its class needs torchvision)
    (folder / "preprocessor_config.json").write_text(
        '{"image_processor_type": "Sam2ImageProcessorFast", "size": {"height": 128, "width": 128}, '
        '"image_mean": [0.485, 0.456, 0.406], "image_std": [0.229, 0.224, 0.225], "rescale_factor": 0.00392156862745098}')


def section(weights, **kw) -> SegmentationConfig:
    florence, sam2 = weights
    return SegmentationConfig(backend="florence2_sam2", florence2_sam2=Florence2Sam2Config(
        florence_model=str(florence), sam2_model=str(sam2), device="cpu", **kw))


def expected_box() -> np.ndarray:
    """Florence-2's dequantisation of the answer: bin centres, (b + 0.5) x size / 1000."""
    b = np.array(ANSWER_BINS, float) + 0.5
    return b * np.array([W, H, W, H]) / 1000.0


# --------------------------------------------------------------------------- tests
@pytest.mark.models
def test_florence_boxes_in_pixels(weights):
    from perception.segmentation.florence2_sam2 import _load_florence, detect_boxes
    florence = _load_florence(str(weights[0]), "cpu", "float32")
    import torch
    boxes, labels = detect_boxes(florence, scene_frame().rgb, "<OD>", "", Florence2Sam2Config(), torch.device("cpu"),
                                 torch.float32)
    assert labels == ["cup"]
    assert boxes.shape == (1, 4) and np.allclose(boxes[0], expected_box(), atol=1.0)


@pytest.mark.models
def test_sam2_masks_lie_in_their_boxes(weights):
    import torch
    from perception.segmentation.florence2_sam2 import _load_sam2, sam2_masks
    sam2 = _load_sam2(str(weights[1]), "cpu", "float32")
    boxes = np.array([[3.2, 4.0, 30.4, 20.0], [10.0, 10.0, 63.9, 47.9], [0.0, 0.0, 8.0, 8.0]])
    rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    for threshold in (0.0, -20.0):
        masks, scores = sam2_masks(sam2, rgb, boxes, Florence2Sam2Config(mask_threshold=threshold),
                                   torch.device("cpu"), torch.float32)
        assert masks.shape == (3, H, W) and masks.dtype == bool
        assert scores.shape == (3,) and np.all((scores >= 0) & (scores <= 1))
        v, u = np.mgrid[:H, :W] + 0.5
        for m, (x0, y0, x1, y1) in zip(masks, boxes):
            inside = (u >= x0) & (u <= x1) & (v >= y0) & (v <= y1)
            assert not (m & ~inside).any()
    # at the lowest threshold SAM2's random logits keep every pixel of the box
    assert masks[0].sum() == ((u >= 3.2) & (u <= 30.4) & (v >= 4.0) & (v <= 20.0)).sum()
    empty, s = sam2_masks(sam2, rgb, np.zeros((0, 4)), Florence2Sam2Config(), torch.device("cpu"), torch.float32)
    assert empty.shape == (0, H, W) and s.shape == (0,)


@pytest.mark.models
def test_whole_backend_gives_detections_like_the_geometric_one(weights):
    frame = scene_frame()
    res = SEGMENTERS["florence2_sam2"](frame, "", section(weights, mask_threshold=-20.0), workspace=WORKSPACE)
    assert res.n_found == 1 and len(res.detections) == 1, res.message
    d = res.detections[0]
    assert isinstance(d, Detection) and d.source == "florence2_sam2" and d.label == "cup"
    assert d.mask.shape == (H, W) and d.mask.dtype == bool and 0.0 <= d.score <= 1.0
    assert np.allclose(d.attributes["florence_box"], expected_box(), atol=1.0)  # Florence-2 rounds to pixels
    x0, y0, x1, y1 = d.attributes["florence_box"]
    v, u = np.mgrid[:H, :W] + 0.5
    assert not (d.mask & ~((u >= x0) & (u <= x1) & (v >= y0) & (v <= y1))).any()
    bx0, by0, bx1, by1 = d.box
    assert d.mask[by0:by1, bx0:bx1].sum() == d.mask.sum() and x0 - 1 <= bx0 and bx1 <= x1 + 1
    # the attributes are measured as for every backend: 10 cm above the fitted table plane
    assert d.attributes["height_m"] == pytest.approx(0.1, abs=0.005)
    assert np.allclose(res.table_plane, [0, 0, 1, 0], atol=1e-6)
    assert set(res.timings_ms) == {"load", "detect", "masks", "filter", "total"}
    assert res.timings_ms["total"] > 0
    assert res.gpu_peak_mb == {"detect": 0.0, "masks": 0.0}
    assert isinstance(d.to_dict()["attributes"]["colour"], str)
    # the prompt: Florence-2's label words select, then the attribute grammar
    assert len(SEGMENTERS["florence2_sam2"](frame, "the cup", section(weights, mask_threshold=-20.0),
                                            workspace=WORKSPACE).detections) == 1
    none = SEGMENTERS["florence2_sam2"](frame, "purple", section(weights, mask_threshold=-20.0), workspace=WORKSPACE)
    assert none.detections == [] and none.n_found == 1 and "purple" in none.message


@pytest.mark.models
def test_drops_what_the_depth_does_not_support(weights):
    cfg = section(weights, mask_threshold=-20.0)
    outside = np.array([[0.3, 0.3, -0.01], [0.5, 0.5, 0.4]])  # the workspace does not hold the block
    res = SEGMENTERS["florence2_sam2"](scene_frame(), "", cfg, workspace=outside)
    assert res.detections == [] and "'cup' (outside the workspace" in res.message
    no_depth = scene_frame()
    no_depth.depth[:, 14:50] = 0.0  # most of the box without readings
    res = SEGMENTERS["florence2_sam2"](no_depth, "", section(weights, mask_threshold=-20.0, min_depth_pixels=400),
                                       workspace=WORKSPACE)
    assert res.detections == [] and "px with depth < 400" in res.message
    flat = scene_frame(depth_in_box=1.0)  # nothing stands on the table: the box is the table
    res = SEGMENTERS["florence2_sam2"](flat, "", cfg, workspace=WORKSPACE)
    assert res.detections == [] and "above the table" in res.message


@pytest.mark.models
def test_grounding_passes_the_prompt_to_florence(weights):
    res = SEGMENTERS["florence2_sam2"](scene_frame(), "red cup", section(weights, task="grounding", mask_threshold=-20.0),
                                       workspace=WORKSPACE)
    # the crafted decoder answers the same box whatever it is asked; grounding keeps what it grounds
    assert 'grounded "red cup"' in res.message
    assert [d.label for d in res.detections] == ["cup"]
