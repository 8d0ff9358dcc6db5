# best of study PredatorPrey-6__ccfpg: ccfpg on PredatorPrey-6, value 7.8 (trial 13)
# ccfpg train --env PredatorPrey-6 --algo ccfpg --config best.yaml
# params = yaml.safe_load(open('best.yaml')); CCFPG(env, **params)
message_dim: 8
actor_lr: 0.0005768682236235211
critic_lr: 0.00039252639299402434
comm_lr: 0.028986896883812428
