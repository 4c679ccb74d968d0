# Style-stage recipes, sourced by scripts/style_experiments.sh and scripts/lodo.sh (one place):
# SHIPPED = the shipped run's overrides (model/weights/README.md); CHANGE[name] = what a candidate adds.
# shellcheck disable=SC2034
# The shipped run's overrides (model/weights/README.md); each candidate adds its change.
SHIPPED="--lr 3e-4 --set loss.w_style=1.0 --set loss.style_ramp_epochs=0 --set loss.w_supcon=0.5 --set loss.w_content=1.0"
declare -A CHANGE=(
    [base]=""                                                            # the shipped recipe (paper design)
    [film]="--set mpsm.decoder_film=true"                                # style also FiLM-modulates the decoder
    [film-code2]="--set mpsm.decoder_film=true --set loss.w_rec_code=2.0"  # + latent target E(x*) weighted up
    [code2]="--set loss.w_rec_code=2.0"                                  # latent target alone
    [film-code4]="--set mpsm.decoder_film=true --set loss.w_rec_code=4.0"  # the latent target weighted up further
    [film-tune]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true"  # + the branch's own decoder, fine-tuned
    [tune]="--set mpsm.decoder_tune=true"                                # paper design + its own decoder, fine-tuned
    [film-tune-p4]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0"  # L_plain x4
    [film-tune-aug]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set augment.mirror_p=0.5 --set augment.ref_speed=0.1"  # the shipped recipe + mirroring, reference speed +-10 %
    [film-tune-p4-aug]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set augment.mirror_p=0.5 --set augment.ref_speed=0.1"  # + mirroring, reference speed +-10 %
    [film-tune-p4-s3]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_style=3.0"  # style guidance (classifier A) x3
    [film-tune-p4-foot]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_foot=1.0"  # + L_foot: feet do not slide while the output claims contact
    [film-tune-p4-s3c2]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_style=3.0 --set loss.w_content=2.0"  # + content guidance x2
    [film-tune-p4-root]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_root=1.0"  # L_root alone (which of foot-root's two terms costs the style)
    [film-tune-p4-root-c2]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_root=1.0 --set loss.w_content=2.0"  # the shipped recipe, content guidance x2: more content kept at a given strength?
    [film-tune-p4-root-d1]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_root=1.0 --set style_optim.lr_mult_decoder=1.0"  # the shipped recipe, the tuned decoder at the full rate (0.2x): may it draw more style?
    [film-tune-p4-root-code2]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_root=1.0 --set loss.w_rec_code=2.0"  # the shipped recipe, the latent target E(x*) weighted up (0.5 -> 2)
    [film-tune-p4-foot-root]="--set mpsm.decoder_film=true --set mpsm.decoder_tune=true --set loss.w_plain=4.0 --set loss.w_foot=1.0 --set loss.w_root=1.0"  # + L_foot with L_root: the root velocity held to the target's, so the feet cannot be stilled by slowing the body
)


# Backbone variants (scripts/backbone_experiments.sh): what each adds to the shipped `small` backbone run
# (2,400 steps, lr 6e-4). The FSQ bottleneck of the first `small` backbone was 4 dims (8,5,5,5) per 4 frames; the
# variants widen it (no codebook is learnt, so a wider FSQ costs nothing at run time); `small` has 8 since 12-21.
declare -A BB_CHANGE=(
    [bb-base]=""                                                         # the small config as it is (8 FSQ dims since 12-21)
    [bb-fsq4]="--set backbone.fsq.levels=[8,5,5,5]"                      # the first backbone's (the paper's) 4 FSQ dims
    [bb-fsq6]="--set backbone.fsq.levels=[8,8,8,5,5,5]"                  # 6 FSQ dims
    [bb-fsq8]="--set backbone.fsq.levels=[8,8,8,8,5,5,5,5]"              # 8 FSQ dims
    [bb-fsq8-long]="--set backbone.fsq.levels=[8,8,8,8,5,5,5,5]"         # the same, run with STEPS=4800
    [bb-xlong]=""                                                        # the shipped backbone's recipe, run with STEPS=9600 (twice its steps)
    [bb-warm2]="--init runs/bb-warm/backbone/backbone.safetensors --lr 2e-4 --warmup 300"  # bb-warm restarted again (a new cosine at lr 2e-4); STEPS=7200
    [bb-warm]="--init model/weights/backbone.safetensors --lr 3e-4 --warmup 300"  # a warm restart of the shipped backbone (bb-xlong): its weights, a new cosine at half the rate; STEPS=9600
)
BB_RECIPE="--lr 6e-4 --val-every 400 --save-every 200"
