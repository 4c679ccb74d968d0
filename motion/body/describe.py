"""Body descriptions: beta -> natural-language text (measurement templates and qualitative words).

Measurements come from the compact shape model (height, chest, waist, hip, arm and leg length in
centimetres, mass in kilograms). ``MEASUREMENT_TEMPLATES`` are ten-plus phrasings in the spirit of
the MorphoStyle paper ("A person standing H cm tall, with a chest circumference of C cm ...");
``QUALITATIVE_TEMPLATES`` use words ("a tall, slim elderly woman") chosen by ``qualities``:

* gender: gender < 0.3 man/boy, > 0.7 woman/girl, otherwise person/child;
* age (years, Anny's mapping): < 13 child, < 18 teenager, < 30 young, < 60 adult (middle-aged
  from 40), otherwise elderly;
* height for adults, relative to 176 cm (male) / 163 cm (female) interpolated by gender:
  < -12 cm very short, < -5 cm short, > +5 cm tall, > +12 cm very tall; children are "small" or
  "tall for their age" against Anny's median height for their age;
* build by body-mass index: < 18.5 slim/thin, > 25 heavy/stocky, > 30 very heavy; muscle > 0.75
  adds "muscular".

Conventions: metres inside, centimetres and kilograms in text. Numpy only.
"""

from __future__ import annotations

import numpy as np

from morphostyle.motion.body.presets import age_to_years, resolve_body

MEASUREMENT_TEMPLATES: tuple[str, ...] = (
    "A person standing {height} cm tall, with a chest circumference of {chest} cm, a waist of {waist} cm "
    "and hips of {hip} cm.",
    "Body measurements: height {height} cm, chest {chest} cm, waist {waist} cm, hips {hip} cm, "
    "weight {mass} kg.",
    "A {height} cm tall {noun} weighing {mass} kg.",
    "This {noun} is {height} cm tall and weighs {mass} kg, with arms {arm} cm long and legs {leg} cm long.",
    "Height: {height} cm. Weight: {mass} kg. Chest: {chest} cm. Waist: {waist} cm. Hip: {hip} cm.",
    "A {noun} aged {age}, {height} cm tall, {mass} kg.",
    "Someone who is {height_m} m tall with a {waist} cm waist.",
    "A {noun} of height {height} cm, arm length {arm} cm and leg length {leg} cm.",
    "Stature {height} cm; chest girth {chest} cm; waist girth {waist} cm; hip girth {hip} cm.",
    "{Article} {noun} about {feet} feet {inches} inches tall, weighing around {pounds} pounds.",
    "A body {height} cm in height and {mass} kg in mass, aged {age}.",
    "Measurements of the character: {height} cm tall, chest {chest} cm, hips {hip} cm, {mass} kg.",
)
QUALITATIVE_TEMPLATES: tuple[str, ...] = (
    "{article} {adjs} {noun}",
    "{Article} {adjs} {noun}.",
    "A person who looks like {article} {adjs} {noun}.",
    "The character is {article} {adjs} {noun}.",
    "a {noun} who is {adjs_and}",
    "Body type: {adjs} {noun}.",
)


def qualities(beta: np.ndarray, measurements: dict[str, float] | None = None) -> dict[str, str | list[str]]:
    """Qualitative words of one body: ``noun``, ``age_word`` and the list ``adjectives``."""
    from morphostyle.motion.body.shape_model import measurements_for

    beta = resolve_body(beta)
    m = measurements or measurements_for(beta)
    years = float(age_to_years(beta[1]))
    g = beta[0]
    child = years < 13
    if child:
        noun = "boy" if g < 0.3 else "girl" if g > 0.7 else "child"
    elif years < 18:
        noun = "teenage boy" if g < 0.3 else "teenage girl" if g > 0.7 else "teenager"
    else:
        noun = "man" if g < 0.3 else "woman" if g > 0.7 else "person"
    age_word = ""
    if 18 <= years < 30:
        age_word = "young"
    elif 40 <= years < 60:
        age_word = "middle-aged"
    elif years >= 60:
        age_word = "elderly"
    h_cm = m["height"] * 100
    adjs: list[str] = []
    if child or years < 18:
        ref = _median_height_cm(beta)
        if h_cm < ref - 6:
            adjs.append("small")
        elif h_cm > ref + 6:
            adjs.append("tall")
    else:
        ref = 176.0 * (1 - g) + 163.0 * g
        d = h_cm - ref
        adjs += (["very short"] if d < -12 else ["short"] if d < -5 else
                 ["very tall"] if d > 12 else ["tall"] if d > 5 else [])
    bmi = m["mass"] / max(m["height"], 1e-6) ** 2
    if not child:
        adjs += (["thin"] if bmi < 17.5 else ["slim"] if bmi < 19.5 else
                 ["very heavy"] if bmi > 30 else ["heavy"] if bmi > 25.5 else [])
    if beta[2] > 0.75:
        adjs.append("muscular")
    if age_word:
        adjs.append(age_word)
    return {"noun": noun, "age_word": age_word, "adjectives": adjs}


def _median_height_cm(beta: np.ndarray) -> float:
    """Height of the same body with Anny's median height-for-age (the sampler's table)."""
    from morphostyle.motion.body.presets import HEIGHT_AGE_ANCHORS, HEIGHT_BETA_PARAMS
    from morphostyle.motion.body.shape_model import measurements_for

    a_tab, b_tab = HEIGHT_BETA_PARAMS["male" if beta[0] < 0.5 else "female"]
    a = np.interp(beta[1], HEIGHT_AGE_ANCHORS, a_tab)
    b = np.interp(beta[1], HEIGHT_AGE_ANCHORS, b_tab)
    ref = beta.copy()
    ref[4] = a / (a + b)
    return measurements_for(ref)["height"] * 100


def _fields(beta: np.ndarray) -> dict[str, str]:
    from morphostyle.motion.body.shape_model import measurements_for

    m = measurements_for(beta)
    q = qualities(beta, m)
    total_in = m["height"] / 0.0254
    feet, inches = divmod(round(total_in), 12)
    adjs = list(q["adjectives"])
    noun = str(q["noun"])
    adj_text = ", ".join(adjs) or "average-looking"
    article = "an" if adj_text[:1] in "aeiou" else "a"
    return {
        "height": f"{m['height'] * 100:.0f}", "height_m": f"{m['height']:.2f}",
        "chest": f"{m['chest'] * 100:.0f}", "waist": f"{m['waist'] * 100:.0f}", "hip": f"{m['hip'] * 100:.0f}",
        "arm": f"{m['arm_length'] * 100:.0f}", "leg": f"{m['leg_length'] * 100:.0f}",
        "mass": f"{m['mass']:.0f}", "pounds": f"{m['mass'] / 0.45359237:.0f}",
        "feet": f"{feet}", "inches": f"{inches}", "age": f"{float(age_to_years(beta[1])):.0f}",
        "noun": noun, "adjs": adj_text,
        "adjs_and": " and ".join(adjs) if adjs else "of average build",
        "article": article, "Article": article.capitalize(),
    }


def describe(beta: np.ndarray | str, template: int | None = None, kind: str = "measurements",
             rng: np.random.Generator | int | None = None) -> str:
    """One description of a body. ``kind`` is "measurements" or "qualitative"; ``template`` picks
    one (index) or, when None, one is drawn with ``rng`` (seeded; default the first)."""
    beta = resolve_body(beta)
    templates = MEASUREMENT_TEMPLATES if kind == "measurements" else QUALITATIVE_TEMPLATES
    if template is None:
        template = 0 if rng is None else int(np.random.default_rng(rng).integers(len(templates)))
    text = templates[template % len(templates)].format(**_fields(beta))
    return text[0].upper() + text[1:]


def describe_all(beta: np.ndarray | str) -> list[str]:
    """Every template applied to one body (measurement ones first)."""
    f = _fields(resolve_body(beta))
    out = [t.format(**f) for t in MEASUREMENT_TEMPLATES + QUALITATIVE_TEMPLATES]
    return [t[0].upper() + t[1:] for t in out]
