# the session 17-24 reproduction's command (reports/cpu/*/README.md), with ccm_noprior_all10's third fit (session 26)
# and its fourth and fifth (seeds 3, 4: session 27)
ARGS=(profile=cpu data_dir=data/default
'profile.models=[ccm,mfm,recon_ccm,ss_ccm,ccm_no_dist,ccm_no_force]'
'profile.representation_seeds.ccm=[1,2]' profile.fusion_comparison=false
'profile.rl.models=[ccm,ccm.seed1,ccm.seed2,mfm,recon_ccm,ss_ccm,ccm_no_dist,ccm_no_force,ccm_noprior,ccm_noprior.seed1,ccm_noprior_all10,ccm_noprior_all10.seed1,ccm_noprior_all10.seed2,ccm_noprior_all10.seed3,ccm_noprior_all10.seed4]'
'profile.rl.dropout.models=[]'
'profile.rl.refits.texture_corrected.models=[ccm,ccm.seed1,ccm.seed2]'
'profile.rl.refits.texture_mlp.models=[ccm,ccm.seed1,ccm.seed2,mfm,recon_ccm,ccm_no_dist,ccm_no_force,ccm_noprior,ccm_noprior.seed1,ccm_noprior_all10,ccm_noprior_all10.seed1,ccm_noprior_all10.seed2,ccm_noprior_all10.seed3,ccm_noprior_all10.seed4]'
'profile.rl.pure.models=[]'
'profile.rl.whiten.models=[ccm]' 'profile.rl.whiten_dropout.models=[]' 'profile.rl.distill.models=[]'
'profile.rl.closed_loop.models=[]' 'profile.rl.correct.models=[ccm+texture_corrected,ccm.seed1+texture_mlp]'
'~profile.extra_models'
'+profile.extra_models={ccm_noprior:{model:ccm,overrides:["fusion.prior_precision=0"],name:"CCM (PoE without the prior expert)"},ccm_noprior_all10:{model:ccm,overrides:["fusion.prior_precision=0","model.distance.drops=all","model.weights.distance=10"],name:"CCM (PoE without the prior expert, all-drop distance ×10)"}}'
'profile.representation_seeds.ccm_noprior=[1]' 'profile.representation_seeds.ccm_noprior_all10=[1,2,3,4]'
"profile.rl.evaluate_overrides=['rl.eval_workers=1']"
'~profile.evaluate.extra_scores'
'+profile.evaluate.extra_scores={consistency_texture:[ccm,mfm,recon_ccm,ccm_no_dist,ccm_no_force],consistency_texture-conformal:[ccm]}'
'profile.rl.refits.corrected.models=[ccm]' 'profile.rl.refits.texture.models=[ccm]'
'profile.rl.seeds=[0,1,2]' progress=false)
# session 27's rows beyond the paper (the profile keys exist from session 27 on): the weight-averaged actor
# (rl.actor_ema) on fits 3 and 4, selection and evaluation with sampled actions (rl.eval_stochastic) on fit 4
EMA_ARGS=('profile.rl.ema.models=[ccm_noprior_all10.seed3,ccm_noprior_all10.seed4]' 'profile.rl.sampled.models=[ccm_noprior_all10.seed4]')
