"""Text to shape (the paper's S2FM, text -> beta): measurement parsing plus a small learned head.

``text_to_shape("a 190 cm tall heavy man")`` returns a ``TextShape`` with the beta (6,), what was
parsed, and messages. Two parts:

1. **Parsing** (``parse_text``): quantities with units (cm, mm, m, ft/in incl. 5'10", kg, lb) are
   assigned to height, chest, waist, hip, arm or leg length, or mass by the nearest keyword
   (a bare length between 1.0 and 2.3 m is a height); ages ("35-year-old", "aged 70") and gender
   words (man, woman, boy, girl, male, female, ...) fix those beta entries directly.
2. **Learned head** (``ShapeHead``): an MLP (384 + V) -> 128 -> 6 (sigmoid) on the offline
   sentence encoder (``text_encoder.py``, all-MiniLM-L6-v2) plus the presence of V body words
   (``vocabulary()``, so known words count whatever the phrasing), trained on generated qualitative descriptions
   of bodies from the realistic sampler (``describe.py`` words with synonyms); it gives the beta
   prior for everything the numbers do not say ("a short, heavy old woman").

The parsed measurements are then matched by least squares starting from the head's beta
(``motion.shape_fit.fit_measurements``). Text without any body word or measurement, implausible
numbers, and contradictions ("tall short", two different heights, "man" and "woman") produce a
message and fall back to neutral for what they concern; this never raises on any string.
Weights: ``weights/text2shape.safetensors`` (committed, ~200 kB); retrain and evaluate with
``python -m morphostyle.model.text2shape --train``. Units: metres and kg inside.
"""

from __future__ import annotations

import argparse
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from morphostyle.errors import DataError
from morphostyle.model.checkpoint import WEIGHTS_DIR
from morphostyle.motion.body.presets import BETA_DIM, NEUTRAL_BETA, BetaSampler, age_to_years, years_to_age
from morphostyle.motion.body.shape_model import MEASUREMENT_NAMES

WEIGHTS = WEIGHTS_DIR / "text2shape.safetensors"
TEXT_DIM = 384

# ------------------------------------------------------------------------------------ parsing

_NUM = r"(\d+(?:[.,]\d+)?)"
_KEYWORDS = {
    "height": ("tall", "height", "stature", "standing", "stands", "high"),
    "chest": ("chest", "bust"),
    "waist": ("waist",),
    "hip": ("hip", "hips", "seat"),
    "arm_length": ("arm", "arms", "sleeve"),
    "leg_length": ("leg", "legs", "inseam", "inside leg"),
    "mass": ("weigh", "weighs", "weighing", "weight", "mass", "heavy"),
}
_PLAUSIBLE = {  # metres / kg
    "height": (0.5, 2.5), "chest": (0.4, 1.8), "waist": (0.35, 1.8), "hip": (0.4, 1.8),
    "arm_length": (0.2, 0.9), "leg_length": (0.3, 1.4), "mass": (8.0, 250.0),
}
_MALE = ("man", "men", "male", "guy", "gentleman", "boy", "he", "his", "father", "husband", "masculine")
_FEMALE = ("woman", "women", "female", "lady", "girl", "she", "her", "mother", "wife", "feminine")
_ANTONYMS = (
    (("tall", "lanky"), ("short", "small", "tiny", "petite")),
    (("heavy", "fat", "obese", "overweight", "chubby", "stocky", "plump"), ("thin", "slim", "skinny", "slender")),
    (("old", "elderly", "senior", "aged"), ("young", "child", "kid", "baby", "toddler")),
)
BODY_WORDS = set(
    w for pair in _ANTONYMS for side in pair for w in side
) | set(_MALE) | set(_FEMALE) | {
    "person", "adult", "teenager", "teen", "muscular", "athletic", "average", "build", "body", "boy",
    "girl", "giant", "big", "large", "strong", "weak", "frail", "middle-aged", "toddler", "kid",
    "broad", "wide", "narrow", "character", "human", "someone", "people",
}


@dataclass
class Parsed:
    """What the parser found: measurements (metres / kg), fixed beta entries, and messages."""

    measurements: dict[str, float] = field(default_factory=dict)
    fixed: dict[str, float] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    words: set[str] = field(default_factory=set)


def _float(s: str) -> float:
    return float(s.replace(",", "."))


def _assign(text: str, start: int, end: int, unit_kind: str) -> str | None:
    """Measurement name of a quantity at text[start:end] by the nearest keyword (40 chars around)."""
    if unit_kind == "mass":
        return "mass"
    best, best_d = None, 10**9
    for name, words in _KEYWORDS.items():
        if name == "mass":
            continue
        for w in words:
            for m in re.finditer(rf"\b{re.escape(w)}\b", text):
                d = start - m.end() if m.end() <= start else m.start() - end
                between = text[m.end() : start] if m.end() <= start else text[end : m.start()]
                if re.search(r"\d", between):  # another quantity sits between them: not ours
                    continue
                if 0 <= d < 40 and d < best_d:
                    best, best_d = name, d
    return best


def parse_text(text: str) -> Parsed:
    """Parse measurements, age and gender words from free text (never raises)."""
    out = Parsed()
    t = " " + str(text).lower().replace("\u2019", "'").replace("\u201d", '"') + " "
    out.words = set(re.findall(r"[a-z][a-z\-]*", t))
    found: dict[str, list[float]] = {}
    spans: list[tuple[int, int]] = []

    def add(name: str | None, value: float, s: int, e: int) -> None:
        spans.append((s, e))
        if name is None:
            if 1.0 <= value <= 2.3:
                name = "height"
            else:
                out.messages.append(f"could not tell what the length {value * 100:.0f} cm in the text measures")
                return
        found.setdefault(name, []).append(value)

    for m in re.finditer(rf"\b(\d)\s*(?:'|ft\b|foot\b|feet\b)\s*(?:{_NUM}\s*(?:\"|''|in\b|inch\b|inches\b)?)?", t):
        ft = int(m.group(1))
        inch = _float(m.group(2)) if m.group(2) else 0.0
        add(_assign(t, m.start(), m.end(), "length") or "height", (ft * 12 + inch) * 0.0254, m.start(), m.end())
    units = (
        (r"cm|centimet(?:er|re)s?", 0.01, "length"), (r"mm|millimet(?:er|re)s?", 0.001, "length"),
        (r"m|met(?:er|re)s?", 1.0, "length"), (r"in|inch|inches|\"", 0.0254, "length"),
        (r"kg|kgs|kilos?|kilograms?", 1.0, "mass"), (r"lbs?|pounds?", 0.45359237, "mass"),
    )
    for pattern, scale, kind in units:
        for m in re.finditer(rf"{_NUM}\s*(?:{pattern})(?![a-z])", t):
            if any(s <= m.start() < e for s, e in spans):
                continue
            add(_assign(t, m.start(), m.end(), kind), _float(m.group(1)) * scale, m.start(), m.end())
    for name, values in found.items():
        lo, hi = _PLAUSIBLE[name]
        ok = [v for v in values if lo <= v <= hi]
        for v in values:
            if not lo <= v <= hi:
                out.messages.append(f"ignored an implausible {name.replace('_', ' ')} of {_show(name, v)}")
        if not ok:
            continue
        if max(ok) - min(ok) > (2.0 if name == "mass" else 0.02):
            out.messages.append(
                f"contradictory {name.replace('_', ' ')} values ({', '.join(_show(name, v) for v in ok)}); "
                "using neutral for it"
            )
            continue
        out.measurements[name] = float(np.mean(ok))
    ages = [int(m.group(1)) for m in re.finditer(r"\b(\d{1,3})\s*-?\s*(?:years?|yrs?|y/o|yo)\b", t)]
    ages += [int(m.group(1)) for m in re.finditer(r"\b(?:aged?|age of)\s*(\d{1,3})\b", t)]
    ages = [a for a in ages if 1 <= a <= 110]
    if ages:
        if max(ages) - min(ages) > 2:
            out.messages.append(f"contradictory ages {sorted(set(ages))}; using neutral age")
        else:
            out.fixed["age"] = float(years_to_age(float(np.mean(ages))))
    male = bool(out.words & set(_MALE))
    female = bool(out.words & set(_FEMALE))
    if male and female:
        out.messages.append("the text names both a male and a female body; using a neutral gender")
        out.fixed["gender"] = 0.5
    elif male:
        out.fixed["gender"] = 0.0
    elif female:
        out.fixed["gender"] = 1.0
    for side_a, side_b in _ANTONYMS:
        if out.words & set(side_a) and out.words & set(side_b):
            a, b = sorted(out.words & set(side_a))[0], sorted(out.words & set(side_b))[0]
            out.messages.append(f"contradictory words {a!r} and {b!r}")
    return out


def _show(name: str, v: float) -> str:
    return f"{v:.0f} kg" if name == "mass" else f"{v * 100:.0f} cm"


# ------------------------------------------------------------------------------- learned head

def vocabulary() -> tuple[str, ...]:
    """Body words of the lexical input channel (every word of the training synonyms and nouns)."""
    words = set(BODY_WORDS)
    for group in list(_SYN_TRAIN.values()) + list(_NOUN_SYN.values()):
        for phrase in group:
            words.update(phrase.split())
    return tuple(sorted(words))


def bag_of_words(texts: list[str]) -> torch.Tensor:
    """(B, len(vocabulary())) 0/1 presence of each body word."""
    vocab = vocabulary()
    index = {w: i for i, w in enumerate(vocab)}
    out = torch.zeros(len(texts), len(vocab))
    for row, text in enumerate(texts):
        for w in re.findall(r"[a-z][a-z\-]*", text.lower()):
            if w in index:
                out[row, index[w]] = 1.0
    return out


class ShapeHead(torch.nn.Module):
    """[sentence embedding (B, 384); body-word presence (B, V)] -> beta (B, 6) in [0, 1]."""

    def __init__(self, hidden: int = 128) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(
            torch.nn.Linear(TEXT_DIM + len(vocabulary()), hidden), torch.nn.GELU(),
            torch.nn.Linear(hidden, BETA_DIM),
        )

    def forward(self, emb: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.net(emb))


_HEAD: list[ShapeHead] = []


def load_head(path: Path = WEIGHTS) -> ShapeHead:
    if not _HEAD:
        from safetensors import safe_open

        if not Path(path).is_file():
            raise DataError(f"the text-to-shape weights are missing: {path}",
                            "reinstall MorphoStyle (they ship in the package) or train them: "
                            "python -m morphostyle.model.text2shape --train")
        from safetensors.torch import load_file

        with safe_open(str(path), framework="pt") as f:
            vocab = (f.metadata() or {}).get("vocabulary", "")
        if vocab != " ".join(vocabulary()):
            raise RuntimeError(f"{path} was trained with another vocabulary; retrain with --train")
        head = ShapeHead()
        head.load_state_dict(load_file(str(path)))
        head.eval()
        _HEAD.append(head)
    return _HEAD[0]


def _encode(texts: list[str]) -> torch.Tensor:
    """(B, 384 + V) head input: sentence embeddings and body-word presence."""
    from morphostyle.model.nets.text_encoder import encode_texts

    return torch.cat([encode_texts(texts), bag_of_words(texts)], dim=1)


@dataclass
class TextShape:
    """Result of ``text_to_shape``: beta (6,), the parse, messages, and whether it fell back."""

    beta: np.ndarray
    parsed: Parsed
    messages: list[str]
    fallback: bool


def text_to_shape(text: str) -> TextShape:
    """Free text -> body (see module doc). Never raises on any string."""
    from morphostyle.motion.body.shape_fit import fit_measurements

    parsed = parse_text(text if isinstance(text, str) else str(text))
    messages = list(parsed.messages)
    known = parsed.words & BODY_WORDS
    if not known and not parsed.measurements and not parsed.fixed:
        messages.append(
            f"no body description found in {str(text)[:60]!r}; using the neutral body "
            "(try e.g. 'a tall heavy man', '180 cm, 80 kg', 'a small child')"
        )
        return TextShape(NEUTRAL_BETA.copy(), parsed, messages, True)
    with torch.no_grad():
        prior = load_head()(_encode([str(text)]))[0].double().numpy()
    contradictions = [m for m in messages if m.startswith("contradictory words")]
    for msg in contradictions:
        # neutral for the contradicted attribute
        word = msg.split("'")[1]
        for (side_a, side_b), cols in zip(_ANTONYMS, ((4,), (3, 2), (1,)), strict=True):
            if word in side_a + side_b:
                prior[list(cols)] = NEUTRAL_BETA[list(cols)]
    for name, value in parsed.fixed.items():
        prior[("gender", "age").index(name)] = value
    beta = fit_measurements(parsed.measurements, parsed.fixed, prior)
    return TextShape(beta, parsed, messages, bool(contradictions))


# --------------------------------------------------------------------------- training data

_SYN_TRAIN = {
    "very tall": ["very tall", "extremely tall", "towering"], "tall": ["tall", "lanky", "tall-ish"],
    "short": ["short", "small", "petite"], "very short": ["very short", "tiny"],
    "thin": ["thin", "skinny", "bony"], "slim": ["slim", "slender", "lean"],
    "heavy": ["heavy", "overweight", "chubby", "stocky"], "very heavy": ["very heavy", "obese", "fat"],
    "muscular": ["muscular", "athletic", "strong"], "young": ["young", "youthful"],
    "middle-aged": ["middle-aged"], "elderly": ["elderly", "old", "senior", "aged"],
    "small": ["small", "little"],
}
_NOUN_SYN = {
    "man": ["man", "guy", "male"], "woman": ["woman", "lady", "female"], "person": ["person", "adult", "human"],
    "boy": ["boy", "young boy"], "girl": ["girl", "young girl"], "child": ["child", "kid"],
    "teenage boy": ["teenage boy", "teen boy"], "teenage girl": ["teenage girl", "teen girl"],
    "teenager": ["teenager", "teen"],
}
TRAIN_TEMPLATES = ("a {adjs} {noun}", "{adjs} {noun}", "the character is a {adjs} {noun}", "a {noun}, {adjs}",
                   "body type: {adjs} {noun}", "this is a {adjs} {noun}", "i want a {adjs} {noun}",
                   "the player character should be a {adjs} {noun}", "imagine a {adjs} {noun}",
                   "here we have a {adjs} {noun}", "a {adjs} {noun} walking", "make the body a {adjs} {noun}",
                   "it is a {adjs} {noun}", "the model shows a {adjs} {noun}", "draw a {adjs} {noun}")
HELDOUT_TEMPLATES = ("picture a {adjs} {noun}", "someone like a {adjs} {noun}", "my avatar is a {adjs} {noun}")


def make_sentence(beta: np.ndarray, rng: np.random.Generator, templates: tuple[str, ...]) -> str:
    from morphostyle.motion.body.describe import qualities

    q = qualities(beta)
    # Words are dropped at random (and nouns made generic) so that the head learns the population
    # mean for whatever a sentence does not say.
    adjs = [str(rng.choice(_SYN_TRAIN.get(a, [a]))) for a in q["adjectives"] if rng.uniform() > 0.2]
    rng.shuffle(adjs)
    noun = str(q["noun"])
    if noun in ("man", "woman", "person") and rng.uniform() < 0.35:
        noun = "person"
    noun = str(rng.choice(_NOUN_SYN.get(noun, [noun])))
    adj_text = (", " if rng.uniform() < 0.5 else " ").join(adjs) if adjs else "average"
    return str(rng.choice(templates)).format(adjs=adj_text, noun=noun).replace("  ", " ")


def training_set(n: int, seed: int, templates: tuple[str, ...]) -> tuple[list[str], np.ndarray]:
    rng = np.random.default_rng(seed)
    sampler = BetaSampler(child_fraction=0.25, child_years=(3.0, 17.0), adult_years=(18.0, 90.0))
    betas = sampler.sample(n, rng)
    return [make_sentence(b, rng, templates) for b in betas], betas


def train(n: int = 4000, epochs: int = 150, seed: int = 0, out: Path = WEIGHTS, log=print) -> ShapeHead:
    """Train the head on generated descriptions and save it (safetensors)."""
    from safetensors.torch import save_file

    torch.manual_seed(seed)
    t0 = time.perf_counter()
    texts, betas = training_set(n, seed, TRAIN_TEMPLATES)
    emb = _encode(texts)
    log(f"{n} training sentences encoded in {time.perf_counter() - t0:.1f} s, e.g. {texts[:3]}")
    target = torch.as_tensor(betas, dtype=torch.float32)
    head = ShapeHead()
    opt = torch.optim.AdamW(head.parameters(), lr=3e-3, weight_decay=1e-4)
    for epoch in range(epochs):
        perm = torch.randperm(n)
        for i in range(0, n, 256):
            idx = perm[i : i + 256]
            loss = torch.nn.functional.smooth_l1_loss(head(emb[idx]), target[idx], beta=0.05)
            opt.zero_grad()
            loss.backward()
            opt.step()
        if epoch % 100 == 0 or epoch == epochs - 1:
            log(f"epoch {epoch}: loss {loss.item():.4f}")
    out.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in head.state_dict().items()}, str(out),
              metadata={"vocabulary": " ".join(vocabulary())})
    _HEAD.clear()
    return head


def evaluate(log=print) -> dict[str, float]:
    """Held-out evaluation: templates/phrasings never seen in training."""
    from morphostyle.motion.body.shape_model import measurements_for

    res: dict[str, float] = {}
    errs = []
    rng = np.random.default_rng(7)
    for _ in range(30):
        h = rng.uniform(1.2, 2.05)
        tmpl = str(rng.choice([
            "someone {h:.0f} cm in height", "my avatar stands {h:.0f} centimetres tall",
            "picture a person of {m:.2f} m", "a {ft}'{inch}\" tall woman", "a man {ft} feet {inch} inches tall",
        ]))
        total_in = h / 0.0254
        ft, inch = divmod(round(total_in), 12)
        text = tmpl.format(h=h * 100, m=h, ft=ft, inch=inch)
        stated = h if "{h" in tmpl or "{m" in tmpl else (ft * 12 + inch) * 0.0254
        got = measurements_for(text_to_shape(text).beta)["height"]
        errs.append(abs(got - stated))
    res["stated_height_err_mean_cm"] = float(np.mean(errs) * 100)
    res["stated_height_err_max_cm"] = float(np.max(errs) * 100)
    h = {w: measurements_for(text_to_shape(t).beta)["height"] for w, t in {
        "tall": "picture a towering person", "neutral": "someone like an average person",
        "short": "my avatar is a petite person", "child": "picture a little kid",
        "adult": "someone like an adult", "thin": "my avatar is a skinny person", "heavy": "picture an obese person",
    }.items()}
    mass = {w: measurements_for(text_to_shape(t).beta)["mass"] for w, t in {
        "heavy": "picture an obese person", "thin": "my avatar is a skinny person",
        "neutral": "someone like an average person",
    }.items()}
    res["order_tall_neutral_short"] = float(h["tall"] > h["neutral"] > h["short"])
    res["order_child_adult"] = float(h["child"] < h["adult"])
    res["order_heavy_thin_mass"] = float(mass["heavy"] > mass["neutral"] > mass["thin"])
    for k, v in h.items():
        res[f"height_{k}_cm"] = v * 100
    for k, v in mass.items():
        res[f"mass_{k}_kg"] = v
    texts, betas = training_set(300, 99, HELDOUT_TEMPLATES)
    with torch.no_grad():
        pred = load_head()(_encode(texts)).double().numpy()
    hp = np.array([measurements_for(b)["height"] for b in pred])
    ht = np.array([measurements_for(b)["height"] for b in betas])
    res["heldout_age_err_mean_years"] = float(np.abs(age_to_years(pred[:, 1]) - age_to_years(betas[:, 1])).mean())
    res["heldout_height_corr"] = float(np.corrcoef(hp, ht)[0, 1])
    return res


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Train / evaluate the text-to-shape head.")
    parser.add_argument("--train", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.train:
        train()
    for k, v in evaluate().items():
        print(f"{k:32s} {v:9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["MEASUREMENT_NAMES", "TextShape", "parse_text", "text_to_shape", "ShapeHead"]
