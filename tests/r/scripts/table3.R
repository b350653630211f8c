# Table III: correlation of every robot metric with every RoSAS factor over the analysed robot
# trials (completed, robot conditions): Pearson and Spearman (cor.test) and the
# repeated-measures correlation of Bakdash & Marusich (2017) from lm(y ~ participant + x).
# Both units: "block" (participant x condition: each metric the mean over the block's trials,
# the block's factor score) and "trial" (every trial with its block's factor score).
# Usage: Rscript table3.R EXPORT_DIR [OUT.json]
script_dir <- dirname(normalizePath(sub("^--file=", "", grep("^--file=", commandArgs(FALSE), value = TRUE)[1])))
source(file.path(script_dir, "common.R"))

rm_corr <- function(x, y, participant) {
  fit <- lm(y ~ factor(participant) + x)
  table <- anova(fit)
  ss_x <- table["x", "Sum Sq"]
  ss_resid <- table["Residuals", "Sum Sq"]
  list(
    rm_r = sign(coef(fit)[["x"]]) * sqrt(ss_x / (ss_x + ss_resid)),
    rm_p = table["x", "Pr(>F)"],
    rm_dof = fit$df.residual
  )
}

correlation_row <- function(data, x, y, unit) {
  keep <- !is.na(data[[x]]) & !is.na(data[[y]])
  xs <- data[[x]][keep]
  ys <- data[[y]][keep]
  who <- data$participant[keep]
  pearson <- cor.test(xs, ys, method = "pearson")
  spearman <- suppressWarnings(cor.test(xs, ys, method = "spearman", exact = FALSE))
  c(
    list(
      unit = unit, x = x, y = y, n = length(xs),
      pearson_r = unname(pearson$estimate), pearson_p = pearson$p.value,
      spearman_rho = unname(spearman$estimate), spearman_p = spearman$p.value
    ),
    rm_corr(xs, ys, who)
  )
}

blocks_of <- function(robot, metrics, factors) {
  # One row per participant x condition; a metric's mean over the block's non-missing values
  # (NA when the block has none), the factor score of the block (the same on all its trials).
  keys <- unique(robot[, c("participant", "condition")])
  block <- paste(robot$participant, robot$condition, sep = "\r")
  key <- paste(keys$participant, keys$condition, sep = "\r")
  for (column in c(metrics, factors)) {
    means <- tapply(robot[[column]], block, function(v) if (all(is.na(v))) NA_real_ else mean(v, na.rm = TRUE))
    keys[[column]] <- as.numeric(means[key])
  }
  keys
}

args <- export_dir_arg()
d <- study_data(args$dir)
blocks <- blocks_of(d$robot, d$metrics, d$factors)
rows <- list()
for (unit in c("block", "trial")) {
  data <- if (unit == "block") blocks else d$robot
  for (x in d$metrics) for (y in d$factors) {
    rows[[length(rows) + 1]] <- correlation_row(data, x, y, unit)
  }
}
write_result(list(tool = paste("R", getRversion()), table_3 = rows), args$out)
