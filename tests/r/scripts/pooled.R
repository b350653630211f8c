# Pooled mixed model over studies with lme4: condition fixed, participants nested in studies
# (random intercepts of study and participant-within-study). LRT of condition from ML fits,
# EMMs and Holm pairwise contrasts from the REML fit (emmeans, asymptotic df).
# Usage: Rscript pooled.R DIR OUT.json [--measures=a,b] [--levels=a,b] (reads DIR/cells.csv:
# study, participant, condition, measures; --levels orders the conditions, default alphabetical).
script_dir <- dirname(normalizePath(sub("^--file=", "", grep("^--file=", commandArgs(FALSE), value = TRUE)[1])))
source(file.path(script_dir, "common.R"))
suppressPackageStartupMessages({ library(lme4); library(emmeans) })
control <- lmerControl(optimizer = "bobyqa", optCtrl = list(rhobeg = 2e-4, rhoend = 2e-11))
fit <- function(...) suppressMessages(lmer(...))
args <- export_dir_arg()
cells <- read_export(args$dir, "cells")
cells$condition <- if (is.null(args$levels)) factor(cells$condition) else factor(cells$condition, levels = args$levels)
measures <- measure_columns(cells, args)
out <- lapply(measures, function(dv) {
  data <- droplevels(cells[!is.na(cells[[dv]]), ])  # a condition without values: no level
  formula <- as.formula(paste0(dv, " ~ condition + (1 | study/participant)"))
  null_formula <- as.formula(paste0(dv, " ~ 1 + (1 | study/participant)"))
  full_ml <- fit(formula, data = data, REML = FALSE, control = control)
  null_ml <- fit(null_formula, data = data, REML = FALSE, control = control)
  lrt <- anova(null_ml, full_ml)
  reml <- fit(formula, data = data, REML = TRUE, control = control)
  vc <- as.data.frame(VarCorr(reml))
  emm <- emmeans(reml, ~condition, lmer.df = "asymptotic")
  means <- summary(emm, infer = c(TRUE, FALSE))
  pairs_ <- summary(pairs(emm, reverse = FALSE, adjust = "none"), infer = c(FALSE, TRUE))
  holm <- summary(pairs(emm, reverse = FALSE, adjust = "holm"), infer = c(FALSE, TRUE))
  list(
    measure = dv,
    var_participant = vc$vcov[vc$grp == "participant:study"],
    var_study = vc$vcov[vc$grp == "study"], var_residual = sigma(reml)^2,
    loglik_reml = as.numeric(logLik(reml)),
    lrt_chi2 = lrt$Chisq[2], lrt_df = lrt$Df[2], lrt_p = lrt[["Pr(>Chisq)"]][2],
    loglik_ml_full = as.numeric(logLik(full_ml)), loglik_ml_null = as.numeric(logLik(null_ml)),
    emmeans = lapply(seq_len(nrow(means)), function(i) list(
      condition = as.character(means$condition[i]), estimate = means$emmean[i], se = means$SE[i],
      ci_low = means$asymp.LCL[i], ci_high = means$asymp.UCL[i])),
    contrasts = lapply(seq_len(nrow(pairs_)), function(i) {
      ab <- strsplit(as.character(pairs_$contrast[i]), " - ", fixed = TRUE)[[1]]
      list(a = ab[1], b = ab[2], estimate = pairs_$estimate[i], se = pairs_$SE[i],
           z = pairs_$z.ratio[i], p = pairs_$p.value[i], p_holm = holm$p.value[i])
    })
  )
})
writeLines(toJSON(out, auto_unbox = TRUE, digits = NA), args$out)
