"""Content and style labels across the datasets, with synonyms merged, and clip captions.

The Bandai Namco datasets 1 and 2 label their clips with content (what is done) and style (how)
names of their own. This module is the one table that maps each dataset's names onto MorphoStyle's
merged label sets: true synonyms are merged (dataset 1's ``old``, ``tired`` and ``masculinity``
are dataset 2's ``elderly``, ``exhausted`` and ``masculine``; ``normal``, ``active``,
``feminine``, ``walk`` and ``run`` are shared), and labels that only look alike stay distinct
(``childish`` is not ``youthful``; dataset 1's one-handed ``bye`` and two-handed ``byebye`` are
not dataset 2's waving takes, which are performed and framed differently). CMU clips carry no
content or style label, only their free-text description.

Captions are short natural-language descriptions used by the text-motion alignment model and the
text-guided joint routing: several variants per content label ("a person walks forward",
"someone waves with their right hand"), optionally with a style phrase ("... in an elderly way").
Left/right mirroring maps content labels to their mirror image (``walk-left`` <-> ``walk-right``).
"""

from __future__ import annotations

# dataset name -> {source label: merged label}
CONTENT_MAP: dict[str, dict[str, str]] = {
    "bandai-1": {
        "walk": "walk", "run": "run", "dash": "dash", "walk-back": "walk-back",
        "walk-left": "walk-left", "walk-right": "walk-right", "bow": "bow", "bye": "bye",
        "guide": "guide", "byebye": "byebye", "respond": "respond", "call": "call",
        "punch": "punch", "kick": "kick", "slash": "slash", "dance-long": "dance-long",
        "dance-short": "dance-short",
    },
    "bandai-2": {
        "walk": "walk", "walk-turn-left": "walk-turn-left", "walk-turn-right": "walk-turn-right",
        "run": "run", "wave-both-hands": "wave-both-hands", "wave-left-hand": "wave-left-hand",
        "wave-right-hand": "wave-right-hand", "raise-up-both-hands": "raise-up-both-hands",
        "raise-up-left-hand": "raise-up-left-hand", "raise-up-right-hand": "raise-up-right-hand",
    },
}

STYLE_MAP: dict[str, dict[str, str]] = {
    "bandai-1": {
        "normal": "normal", "happy": "happy", "sad": "sad", "angry": "angry", "proud": "proud",
        "not-confident": "not-confident", "masculinity": "masculine", "feminine": "feminine",
        "childish": "childish", "old": "elderly", "tired": "exhausted", "active": "active",
        "musical": "musical", "giant": "giant", "chimpira": "chimpira",
    },
    "bandai-2": {
        "active": "active", "elderly": "elderly", "exhausted": "exhausted", "feminine": "feminine",
        "masculine": "masculine", "normal": "normal", "youthful": "youthful",
    },
}


def _ordered(maps: dict[str, dict[str, str]]) -> tuple[str, ...]:
    seen: dict[str, None] = {}
    for table in maps.values():
        for merged in table.values():
            seen.setdefault(merged, None)
    return tuple(seen)


CONTENTS: tuple[str, ...] = _ordered(CONTENT_MAP)  # merged content labels, stable order
STYLES: tuple[str, ...] = _ordered(STYLE_MAP)  # merged style labels, stable order

# One-line meaning of every merged style (used in captions, docs and presets).
STYLE_DESCRIPTIONS: dict[str, str] = {
    "normal": "neutral, unremarkable movement",
    "happy": "light, bouncy, cheerful movement",
    "sad": "slow, drooping, downcast movement",
    "angry": "tense, forceful, aggressive movement",
    "proud": "upright, chest out, confident movement",
    "not-confident": "hesitant, hunched, timid movement",
    "masculine": "broad, heavy, stereotypically masculine movement",
    "feminine": "narrow, graceful, stereotypically feminine movement",
    "childish": "playful, restless, child-like movement",
    "elderly": "slow, careful, stooped movement of an old person",
    "exhausted": "heavy, dragging movement of a tired person",
    "active": "energetic, brisk, lively movement",
    "musical": "rhythmic movement as in a stage musical",
    "giant": "slow, heavy, wide movement of a giant",
    "chimpira": "swaggering movement of a street thug (Japanese chimpira)",
    "youthful": "light, quick, springy movement of a young person",
}

STYLE_ADVERBS: dict[str, tuple[str, ...]] = {
    "normal": ("normally", "in a neutral way"),
    "happy": ("happily", "in a cheerful way"),
    "sad": ("sadly", "in a sad, downcast way"),
    "angry": ("angrily", "in an angry way"),
    "proud": ("proudly", "with a proud, upright posture"),
    "not-confident": ("timidly", "without confidence"),
    "masculine": ("in a masculine way", "with a broad, manly gait"),
    "feminine": ("in a feminine way", "gracefully, like a woman"),
    "childish": ("childishly", "like a playful child"),
    "elderly": ("like an elderly person", "slowly, like an old person"),
    "exhausted": ("wearily", "as if exhausted"),
    "active": ("energetically", "in an active, lively way"),
    "musical": ("like in a musical", "rhythmically, like a stage performer"),
    "giant": ("like a giant", "with heavy, giant steps"),
    "chimpira": ("like a thug", "with a swagger, like a street punk"),
    "youthful": ("youthfully", "like a young person"),
}

CONTENT_CAPTIONS: dict[str, tuple[str, ...]] = {
    "walk": ("a person walks forward", "someone walks straight ahead", "a person takes a walk forward"),
    "run": ("a person runs forward", "someone jogs straight ahead", "a person is running"),
    "dash": ("a person sprints forward", "someone dashes ahead at full speed", "a person dashes"),
    "walk-back": ("a person walks backwards", "someone steps back several times",
                  "a person walks in reverse"),
    "walk-left": ("a person walks to the left", "someone steps sideways to their left",
                  "a person moves left while walking"),
    "walk-right": ("a person walks to the right", "someone steps sideways to their right",
                   "a person moves right while walking"),
    "bow": ("a person bows", "someone bends forward in a bow", "a person takes a bow"),
    "bye": ("a person waves goodbye with one hand", "someone waves a hand to say bye",
            "a person says goodbye with a wave"),
    "guide": ("a person gestures to guide someone", "someone points the way with an arm",
              "a person shows the way with a hand gesture"),
    "byebye": ("a person waves goodbye with both hands", "someone waves both hands to say bye-bye",
               "a person waves energetically with both arms"),
    "respond": ("a person responds to someone", "someone answers with a gesture",
                "a person reacts and responds"),
    "call": ("a person calls out to someone", "someone beckons and calls", "a person hails someone"),
    "punch": ("a person throws a punch", "someone punches forward", "a person strikes with a fist"),
    "kick": ("a person kicks", "someone kicks forward with a leg", "a person performs a kick"),
    "slash": ("a person slashes with a sword", "someone swings a blade", "a person makes a slashing attack"),
    "dance-long": ("a person dances", "someone performs a long dance", "a person dances a routine"),
    "dance-short": ("a person dances briefly", "someone performs a short dance", "a person does a short dance"),
    "walk-turn-left": ("a person walks and turns left", "someone walks forward then turns to the left",
                       "a person makes a left turn while walking"),
    "walk-turn-right": ("a person walks and turns right", "someone walks forward then turns to the right",
                        "a person makes a right turn while walking"),
    "wave-both-hands": ("a person waves both hands", "someone waves with both arms",
                        "a person waves both hands in the air"),
    "wave-left-hand": ("a person waves their left hand", "someone waves with their left hand",
                       "a person waves the left arm"),
    "wave-right-hand": ("a person waves their right hand", "someone waves with their right hand",
                        "a person waves the right arm"),
    "raise-up-both-hands": ("a person raises both hands", "someone lifts both arms up",
                            "a person puts both hands up"),
    "raise-up-left-hand": ("a person raises their left hand", "someone lifts the left arm up",
                           "a person puts the left hand up"),
    "raise-up-right-hand": ("a person raises their right hand", "someone lifts the right arm up",
                            "a person puts the right hand up"),
}

# Content label -> its left/right mirror image (labels absent here are symmetric).
CONTENT_MIRROR: dict[str, str] = {
    "walk-left": "walk-right", "walk-right": "walk-left",
    "walk-turn-left": "walk-turn-right", "walk-turn-right": "walk-turn-left",
    "wave-left-hand": "wave-right-hand", "wave-right-hand": "wave-left-hand",
    "raise-up-left-hand": "raise-up-right-hand", "raise-up-right-hand": "raise-up-left-hand",
}


def merge_content(dataset: str, label: str) -> str:
    """Merged content label for a dataset's own label (KeyError if unknown)."""
    return CONTENT_MAP[dataset][label]


def merge_style(dataset: str, label: str) -> str:
    """Merged style label for a dataset's own label (KeyError if unknown)."""
    return STYLE_MAP[dataset][label]


def mirror_content(label: str | None) -> str | None:
    return CONTENT_MIRROR.get(label, label) if label is not None else None


def clip_captions(content: str | None, style: str | None, description: str | None = None) -> list[str]:
    """Caption variants for a clip: content captions, each also with a style phrase.

    CMU clips pass their free-text ``description`` instead of a content label.
    """
    if content is not None:
        base = list(CONTENT_CAPTIONS[content])
    elif description:
        text = description.strip().rstrip(".")
        base = [f"a person: {text.lower()}", f"motion capture of {text.lower()}"]
    else:
        base = ["a person moves"]
    out = list(base)
    if style is not None and style != "normal":
        adverbs = STYLE_ADVERBS[style]
        out += [f"{b} {adverbs[i % len(adverbs)]}" for i, b in enumerate(base)]
    return out


def markdown_table() -> str:
    """The label table (source labels per merged label) as Markdown, for docs and ``data info``."""
    lines = ["| kind | merged label | Bandai dataset 1 | Bandai dataset 2 |", "|---|---|---|---|"]
    for kind, maps, merged in (("content", CONTENT_MAP, CONTENTS), ("style", STYLE_MAP, STYLES)):
        for label in merged:
            cells = [", ".join(k for k, v in maps[d].items() if v == label) or "-" for d in ("bandai-1", "bandai-2")]
            lines.append(f"| {kind} | {label} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)
