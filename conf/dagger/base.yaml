# `make dagger`: on-policy data (DAgger, Ross et al. 2011; as in Kaufmann et al. 2018 and
# Loquercio et al. 2019 with a privileged expert). Each round flies the current policies, lets
# the expert label every visited state, aggregates those frames with the expert flights
# (datasets/<scale>/dagger.h5) and retrains both policies on policy.h5 + dagger.h5.
rounds: 2
pilots: [BC, BCE-UI5]    # eval models flown to visit states, with the latest policies of the round
episodes: 12             # on-policy flights per pilot and round
laps: 2                  # per flight (ends earlier at a crash or a missed gate)
radius_noise: ${collect.policy.radius_noise}   # the training distribution, not the evaluation's
height_noise: ${collect.policy.height_noise}
seed: ${seed}
