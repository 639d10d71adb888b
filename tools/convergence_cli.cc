#include "tools/convergence_cli.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>

#include "core/file_io.h"
#include "core/parallel.h"
#include "core/progress.h"
#include "tools/plot.h"
#include "train/convergence.h"

namespace evn::tools {

void add_convergence_bench(CLI::App* bench, int& rc) {
  struct Args {
    train::ConvergenceOptions o;
    int threads = 0;
    double tolerance = 0.02;
    std::string out;
  };
  auto a = std::make_shared<Args>();
  auto* c = bench->add_subcommand("convergence",
                                  "Train the event branch on a fixed synthetic distillation task in fp32 and in bf16 from "
                                  "the same seed; write both loss curves (PNG, CSV), the final losses and the per-layer "
                                  "gradient error of bf16 at step 0; exit 1 if the final losses differ by more than --tolerance");
  c->add_option("--steps", a->o.steps, "training steps per precision")->capture_default_str();
  c->add_option("--batch", a->o.batch, "batch size")->capture_default_str();
  c->add_option("--size", a->o.height, "input height = width (multiple of 8)")->capture_default_str();
  c->add_option("--lr", a->o.lr, "AdamW learning rate")->capture_default_str();
  c->add_option("--seed", a->o.seed, "seed of the weights and the input stream")->capture_default_str();
  c->add_option("--eval-every", a->o.eval_every, "held-out evaluation period in steps")->capture_default_str();
  c->add_option("--eval-batch", a->o.eval_batch, "held-out samples")->capture_default_str();
  c->add_option("--tolerance", a->tolerance, "allowed relative difference of the final losses")->capture_default_str();
  c->add_option("--threads", a->threads, "threads (default: all cores)");
  c->add_option("--out", a->out, "directory for losses.csv, loss_curves.png, heldout_curves.png, gradient_error.csv, summary.json")->required();
  c->callback([a, &rc] {
    set_num_threads(a->threads);
    train::ConvergenceOptions o = a->o;
    o.width = o.height;
    o.check();
    std::filesystem::create_directories(a->out);
    const Precision bf16 = effective_precision(Precision::kBf16);
    train::ConvergenceRun run[2];
    std::vector<double> secs(2);
    const Precision precs[2] = {Precision::kFp32, bf16};
    for (int k = 0; k < 2; ++k) {
      Progress bar(std::string("train ") + precision_name(precs[k]), o.steps, "steps");
      const auto t0 = std::chrono::steady_clock::now();
      run[k] = train::run_distillation(o, precs[k], [&](int s, double l) {
        char note[32];
        std::snprintf(note, sizeof note, "loss %.4f", l);
        bar.update(s + 1, note);
      });
      secs[k] = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      bar.finish();
    }
    const std::vector<train::LayerGradientError> ge = train::gradient_error_at_init(o);
    const double f32 = run[0].final_loss(), fb = run[1].final_loss();
    const double rel = std::abs(fb - f32) / std::abs(f32);
    const bool ok = rel <= a->tolerance;

    std::ostringstream csv;
    csv << "step,fp32_train,bf16_train,fp32_heldout,bf16_heldout\n";
    for (int s = 0, e = 0; s < o.steps; ++s) {
      csv << s << "," << run[0].train_loss[s] << "," << run[1].train_loss[s];
      // The held-out score after step s (scored once every --eval-every steps).
      if (e < static_cast<int>(run[0].eval_loss.size()) && run[0].eval_loss[e].first == s + 1) {
        csv << "," << run[0].eval_loss[e].second << "," << run[1].eval_loss[e].second;
        ++e;
      } else {
        csv << ",,";
      }
      csv << "\n";
    }
    const std::string lc = csv.str();
    write_file_atomic(a->out + "/losses.csv", lc.data(), lc.size());
    std::ostringstream g;
    g << "parameter,numel,relative_error,cosine\n";
    for (const auto& e : ge) g << e.name << "," << e.numel << "," << e.relative << "," << e.cosine << "\n";
    const std::string gc = g.str();
    write_file_atomic(a->out + "/gradient_error.csv", gc.data(), gc.size());
    LinePlot p;
    char title[160];
    std::snprintf(title, sizeof title, "event branch, synthetic distillation, batch %lld, %lldx%lld: held-out fp32 %.4f, bf16 %.4f (%.2f%%)",
                  static_cast<long long>(o.batch), static_cast<long long>(o.height), static_cast<long long>(o.width), f32, fb,
                  100 * rel);
    p.title = title;
    p.xlabel = "step";
    p.ylabel = "training loss (moving average of 25 steps)";
    p.smooth = 25;
    for (int k = 0; k < 2; ++k)
      for (int s = 0; s < o.steps; ++s) p.series[std::string(precision_name(precs[k])) + " train"].push_back({s, run[k].train_loss[s]});
    write_line_plot(a->out + "/loss_curves.png", p);
    LinePlot h = p;
    h.ylabel = "held-out loss";
    h.smooth = 1;
    h.series.clear();
    for (int k = 0; k < 2; ++k)
      for (const auto& [s, l] : run[k].eval_loss) h.series[std::string(precision_name(precs[k])) + " held-out"].push_back({s, l});
    write_line_plot(a->out + "/heldout_curves.png", h);
    nlohmann::ordered_json j;
    j["task"] = "synthetic distillation: frozen random event branch teacher (eval, logits x4), fresh inputs each step";
    j["steps"] = o.steps;
    j["batch"] = o.batch;
    j["height"] = o.height;
    j["width"] = o.width;
    j["lr"] = o.lr;
    j["seed"] = o.seed;
    j["threads"] = num_threads();
    j["precision_bf16_ran"] = precision_name(bf16);
    j["eval_every"] = o.eval_every;
    j["eval_batch"] = o.eval_batch;
    j["final_loss"] = "held-out loss after the last step (student in eval mode)";
    j["final_loss_fp32"] = f32;
    j["final_loss_bf16"] = fb;
    j["relative_difference"] = rel;
    j["tolerance"] = a->tolerance;
    j["within_tolerance"] = ok;
    j["seconds_fp32"] = secs[0];
    j["seconds_bf16"] = secs[1];
    const std::string js = j.dump(2) + "\n";
    write_file_atomic(a->out + "/summary.json", js.data(), js.size());

    std::printf("%-40s %10s %12s %9s\n", "parameter (gradient at step 0)", "numel", "rel. error", "cosine");
    for (const auto& e : ge)
      if (e.name.find("weight") != std::string::npos && e.numel > 256)  // the convolutions
        std::printf("%-40s %10lld %12.3e %9.6f\n", e.name.c_str(), static_cast<long long>(e.numel), e.relative, e.cosine);
    std::printf("final held-out loss after %d steps: fp32 %.5f  bf16 %.5f  difference %.2f%% (tolerance %.1f%%): %s\n",
                o.steps, f32, fb, 100 * rel, 100 * a->tolerance, ok ? "OK" : "FAIL");
    std::printf("wall time: fp32 %.1f s, bf16 %.1f s; wrote %s/{losses.csv, loss_curves.png, heldout_curves.png, gradient_error.csv, summary.json}\n",
                secs[0], secs[1], a->out.c_str());
    rc = ok ? 0 : 1;
  });
}

}  // namespace evn::tools
