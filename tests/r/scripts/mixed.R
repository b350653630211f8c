# Linear mixed models beside the RM-ANOVA, with lme4: for each RoSAS factor (unit: response)
# and robot metric (unit: completed robot trial), condition as fixed effect and a participant
# random intercept. Likelihood-ratio test of condition from ML fits (anova(null, full)),
# estimated marginal means and Holm-adjusted pairwise contrasts from the REML fit (emmeans,
# asymptotic df).
# Usage: Rscript mixed.R EXPORT_DIR [OUT.json]
script_dir <- dirname(normalizePath(sub("^--file=", "", grep("^--file=", commandArgs(FALSE), value = TRUE)[1])))
source(file.path(script_dir, "common.R"))
suppressPackageStartupMessages({
  library(lme4)
  library(emmeans)
})

# lme4's default optimiser stops near 1e-6 of the optimum; hcbench profiles the likelihood
# exactly, so tighten it (the comparison is to 1e-6).
control <- lmerControl(optimizer = "bobyqa", optCtrl = list(rhobeg = 2e-4, rhoend = 2e-11))

# A singular fit (participant variance 0) is reported in the result, not as a message.
fit <- function(...) suppressMessages(lmer(...))

mixed_row <- function(data, dv, group, unit) {
  data <- data[!is.na(data[[dv]]), ]
  data$condition <- factor(data$condition)
  # Metrics: the scenario as a fixed effect, unless the data hold a single scenario.
  covariate <- if (unit == "trial" && length(unique(data$scenario)) > 1) "scenario + " else ""
  formula <- paste0(dv, " ~ condition + ", covariate, "(1 | participant)")
  null_formula <- paste0(dv, " ~ ", if (nzchar(covariate)) covariate else "1 + ", "(1 | participant)")
  full_ml <- fit(as.formula(formula), data = data, REML = FALSE, control = control)
  null_ml <- fit(as.formula(null_formula), data = data, REML = FALSE, control = control)
  lrt <- anova(null_ml, full_ml)
  reml <- fit(as.formula(formula), data = data, REML = TRUE, control = control)
  emm <- emmeans(reml, ~condition, lmer.df = "asymptotic")
  means <- summary(emm, infer = c(TRUE, FALSE))
  pairs_ <- summary(pairs(emm, reverse = FALSE, adjust = "none"), infer = c(FALSE, TRUE))
  holm <- summary(pairs(emm, reverse = FALSE, adjust = "holm"), infer = c(FALSE, TRUE))
  list(
    measure = dv, group = group, unit = unit, n_obs = nrow(data),
    n_participants = length(unique(data$participant)),
    lme4_formula = formula, lme4_null_formula = null_formula,
    singular = isSingular(reml),
    var_participant = as.data.frame(VarCorr(reml))$vcov[1],
    var_residual = sigma(reml)^2,
    lrt_chi2 = lrt$Chisq[2], lrt_df = lrt$Df[2], lrt_p = lrt[["Pr(>Chisq)"]][2],
    loglik_ml_full = as.numeric(logLik(full_ml)), loglik_ml_null = as.numeric(logLik(null_ml)),
    emmeans = lapply(seq_len(nrow(means)), function(i) list(
      condition = as.character(means$condition[i]), estimate = means$emmean[i], se = means$SE[i],
      ci_low = means$asymp.LCL[i], ci_high = means$asymp.UCL[i]
    )),
    contrasts = lapply(seq_len(nrow(pairs_)), function(i) {
      ab <- strsplit(as.character(pairs_$contrast[i]), " - ", fixed = TRUE)[[1]]
      list(a = ab[1], b = ab[2], estimate = pairs_$estimate[i], se = pairs_$SE[i],
           z = pairs_$z.ratio[i], p = pairs_$p.value[i], p_holm = holm$p.value[i])
    })
  )
}

args <- export_dir_arg()
d <- study_data(args$dir)
rows <- c(
  lapply(d$factors, function(f) mixed_row(d$responses, f, "factor", "response")),
  lapply(d$metrics, function(m) mixed_row(d$robot, m, "metric", "trial"))
)
write_result(list(tool = paste("lme4", packageVersion("lme4"), "emmeans", packageVersion("emmeans")), mixed_models = rows), args$out)
