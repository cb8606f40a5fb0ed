// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file RayIntegrator.h
 * @brief Private: transfer-function preparation and the per-segment integration rules.
 *
 * Along one cell segment of length L the scalar is linear (paper eq. 1), so the optical
 * properties are known functions of the distance. Three rules integrate the emission-absorption
 * model C = int c(x) tau(x) exp(-int_0^x tau) dx, alpha = 1 - exp(-int_0^L tau):
 *
 * - Trapezoid (paper section 2.3): transfer function at the two face values only, extinction
 *   averaged, colour averaged. Fastest: face values come from a table of extinction and colour
 *   (PreparedTF::LookUp, exact in the bins that hold a node), no logarithm per face. Wrong when
 *   the transfer function has features inside the scalar interval of a cell.
 * - StiffAware: the segment is split where the scalar crosses a transfer-function node, so
 *   colour and opacity are linear in distance on each piece; the optical depth of a piece is
 *   exact (closed form for both conventions), and the emission uses a rule that is exact for
 *   constant extinction with linear colour, applied on sub-pieces of bounded optical depth.
 *   Opaque pieces (unit distance 1e-4 of a cell) therefore keep their front colour, and the
 *   accumulated opacity is exact Beer-Lambert whatever the step. A segment that crosses no node,
 *   is shallow (T <= FastEmissionDepth) and nearly homogeneous (change of -ln(1 - alpha) at most
 *   0.1) takes a fast path: table face values, the mean extinction to second order, the emission
 *   from its moment series and one polynomial exponential (see StiffPolicy::Segment).
 * - Reference: uniform fine midpoint sub-steps, the converged reference for error figures.
 *
 * Transmittance is accumulated multiplicatively, so opacity stays in [0,1] by construction.
 */
#ifndef tetracast_RayIntegrator_h
#define tetracast_RayIntegrator_h

#include "TetraRayCaster.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#if defined(__GNUC__)
#define TETRACAST_INLINE inline __attribute__((always_inline))
#else
#define TETRACAST_INLINE inline
#endif

namespace tetracast
{

/// Table-driven exp and log for the integration rules: the libm versions (and log1p/expm1)
/// were most of the per-step cost. Both are accurate to a few 1e-16 relative, far below what
/// the exact Beer-Lambert tests (1e-6) or 8-bit output can see, deterministic and portable
/// (plain double arithmetic, no FMA, no -march).
namespace fastmath
{
/// 2^(j/32), j = 0..31.
inline constexpr double Exp2Table[32] = {
  0x1.0000000000000p+0, 0x1.059b0d3158574p+0, 0x1.0b5586cf9890fp+0, 0x1.11301d0125b51p+0,
  0x1.172b83c7d517bp+0, 0x1.1d4873168b9aap+0, 0x1.2387a6e756238p+0, 0x1.29e9df51fdee1p+0,
  0x1.306fe0a31b715p+0, 0x1.371a7373aa9cbp+0, 0x1.3dea64c123422p+0, 0x1.44e086061892dp+0,
  0x1.4bfdad5362a27p+0, 0x1.5342b569d4f82p+0, 0x1.5ab07dd485429p+0, 0x1.6247eb03a5585p+0,
  0x1.6a09e667f3bcdp+0, 0x1.71f75e8ec5f74p+0, 0x1.7a11473eb0187p+0, 0x1.82589994cce13p+0,
  0x1.8ace5422aa0dbp+0, 0x1.93737b0cdc5e5p+0, 0x1.9c49182a3f090p+0, 0x1.a5503b23e255dp+0,
  0x1.ae89f995ad3adp+0, 0x1.b7f76f2fb5e47p+0, 0x1.c199bdd85529cp+0, 0x1.cb720dcef9069p+0,
  0x1.d5818dcfba487p+0, 0x1.dfc97337b9b5fp+0, 0x1.ea4afa2a490dap+0, 0x1.f50765b6e4540p+0
};
/// 1/c_j and log(c_j) for c_j = 1 + (j + 1/2)/128, j = 0..127 (log c_j = -log(1/c_j) exactly
/// for the stored reciprocal).
inline constexpr double LogInvC[128] = {
  0x1.fe01fe01fe020p-1, 0x1.fa11caa01fa12p-1, 0x1.f6310aca0dbb5p-1, 0x1.f25f644230ab5p-1,
  0x1.ee9c7f8458e02p-1, 0x1.eae807aba01ebp-1, 0x1.e741aa59750e4p-1, 0x1.e3a9179dc1a73p-1,
  0x1.e01e01e01e01ep-1, 0x1.dca01dca01dcap-1, 0x1.d92f2231e7f8ap-1, 0x1.d5cac807572b2p-1,
  0x1.d272ca3fc5b1ap-1, 0x1.cf26e5c44bfc6p-1, 0x1.cbe6d9601cbe7p-1, 0x1.c8b265afb8a42p-1,
  0x1.c5894d10d4986p-1, 0x1.c26b5392ea01cp-1, 0x1.bf583ee868d8bp-1, 0x1.bc4fd65883e7bp-1,
  0x1.b951e2b18ff23p-1, 0x1.b65e2e3beee05p-1, 0x1.b37484ad806cep-1, 0x1.b094b31d922a4p-1,
  0x1.adbe87f94905ep-1, 0x1.aaf1d2f87ebfdp-1, 0x1.a82e65130e159p-1, 0x1.a574107688a4ap-1,
  0x1.a2c2a87c51ca0p-1, 0x1.a01a01a01a01ap-1, 0x1.9d79f176b682dp-1, 0x1.9ae24ea5510dap-1,
  0x1.9852f0d8ec0ffp-1, 0x1.95cbb0be377aep-1, 0x1.934c67f9b2ce6p-1, 0x1.90d4f120190d5p-1,
  0x1.8e6527af1373fp-1, 0x1.8bfce8062ff3ap-1, 0x1.899c0f601899cp-1, 0x1.87427bcc092b9p-1,
  0x1.84f00c2780614p-1, 0x1.82a4a0182a4a0p-1, 0x1.8060180601806p-1, 0x1.7e225515a4f1dp-1,
  0x1.7beb3922e017cp-1, 0x1.79baa6bb6398bp-1, 0x1.77908119ac60dp-1, 0x1.756cac201756dp-1,
  0x1.734f0c541fe8dp-1, 0x1.713786d9c7c09p-1, 0x1.6f26016f26017p-1, 0x1.6d1a62681c861p-1,
  0x1.6b1490aa31a3dp-1, 0x1.691473a88d0c0p-1, 0x1.6719f3601671ap-1, 0x1.6524f853b4aa3p-1,
  0x1.63356b88ac0dep-1, 0x1.614b36831ae94p-1, 0x1.5f66434292dfcp-1, 0x1.5d867c3ece2a5p-1,
  0x1.5babcc647fa91p-1, 0x1.59d61f123ccaap-1, 0x1.5805601580560p-1, 0x1.56397ba7c52e2p-1,
  0x1.54725e6bb82fep-1, 0x1.52aff56a8054bp-1, 0x1.50f22e111c4c5p-1, 0x1.4f38f62dd4c9bp-1,
  0x1.4d843bedc2c4cp-1, 0x1.4bd3edda68fe1p-1, 0x1.4a27fad76014ap-1, 0x1.4880522014880p-1,
  0x1.46dce34596066p-1, 0x1.453d9e2c776cap-1, 0x1.43a2730abee4dp-1, 0x1.420b5265e5951p-1,
  0x1.40782d10e6566p-1, 0x1.3ee8f42a5af07p-1, 0x1.3d5d991aa75c6p-1, 0x1.3bd60d9232955p-1,
  0x1.3a524387ac822p-1, 0x1.38d22d366088ep-1, 0x1.3755bd1c945eep-1, 0x1.35dce5f9f2af8p-1,
  0x1.34679ace01346p-1, 0x1.32f5ced6a1dfap-1, 0x1.3187758e9ebb6p-1, 0x1.301c82ac40260p-1,
  0x1.2eb4ea1fed14bp-1, 0x1.2d50a012d50a0p-1, 0x1.2bef98e5a3711p-1, 0x1.2a91c92f3c105p-1,
  0x1.293725bb804a5p-1, 0x1.27dfa38a1ce4dp-1, 0x1.268b37cd60127p-1, 0x1.2539d7e9177b2p-1,
  0x1.23eb79717605bp-1, 0x1.22a0122a0122ap-1, 0x1.21579804855e6p-1, 0x1.2012012012012p-1,
  0x1.1ecf43c7fb84cp-1, 0x1.1d8f5672e4abdp-1, 0x1.1c522fc1ce059p-1, 0x1.1b17c67f2bae3p-1,
  0x1.19e0119e0119ep-1, 0x1.18ab083902bdbp-1, 0x1.1778a191bd684p-1, 0x1.1648d50fc3201p-1,
  0x1.151b9a3fdd5c9p-1, 0x1.13f0e8d344724p-1, 0x1.12c8b89edc0acp-1, 0x1.11a3019a74826p-1,
  0x1.107fbbe011080p-1, 0x1.0f5edfab325a2p-1, 0x1.0e40655826011p-1, 0x1.0d24456359e3ap-1,
  0x1.0c0a7868b4171p-1, 0x1.0af2f722eecb5p-1, 0x1.09ddba6af8360p-1, 0x1.08cabb37565e2p-1,
  0x1.07b9f29b8eae2p-1, 0x1.06ab59c7912fbp-1, 0x1.059eea0727586p-1, 0x1.04949cc1664c5p-1,
  0x1.038c6b78247fcp-1, 0x1.02864fc7729e9p-1, 0x1.0182436517a37p-1, 0x1.0080402010080p-1
};
inline constexpr double LogC[128] = {
  0x1.ff00aa2b10ba0p-9, 0x1.7dc475f810a69p-7, 0x1.3cea44346a584p-6, 0x1.b9fc027af919ap-6,
  0x1.1b0d98923d97fp-5, 0x1.58a5bafc8e4d3p-5, 0x1.95c830ec8e3f2p-5, 0x1.d276b8adb0b56p-5,
  0x1.075983598e471p-4, 0x1.253f62f0a1417p-4, 0x1.42edcbea646eep-4, 0x1.60658a93750c4p-4,
  0x1.7da766d7b12d0p-4, 0x1.9ab42462033aep-4, 0x1.b78c82bb0eda0p-4, 0x1.d4313d66cb35dp-4,
  0x1.f0a30c01162a4p-4, 0x1.0671512ca596fp-3, 0x1.14785846742acp-3, 0x1.2266f190a5acdp-3,
  0x1.303d718e47fd5p-3, 0x1.3dfc2b0ecc62ap-3, 0x1.4ba36f39a55e5p-3, 0x1.59338d9982085p-3,
  0x1.66acd4272ad51p-3, 0x1.740f8f54037a3p-3, 0x1.815c0a14357e9p-3, 0x1.8e928de886d41p-3,
  0x1.9bb362e7dfb85p-3, 0x1.a8becfc882f19p-3, 0x1.b5b519e8fb5a6p-3, 0x1.c2968558c18c2p-3,
  0x1.cf6354e09c5ddp-3, 0x1.dc1bca0abec7bp-3, 0x1.e8c0252aa5a60p-3, 0x1.f550a564b7b37p-3,
  0x1.00e6c45ad501dp-2, 0x1.071b85fcd590dp-2, 0x1.0d46b579ab74bp-2, 0x1.136870293a8b0p-2,
  0x1.1980d2dd4236fp-2, 0x1.1f8ff9e48a2f3p-2, 0x1.2596010df763ap-2, 0x1.2b9303ab89d25p-2,
  0x1.31871c9544185p-2, 0x1.3772662bfd85cp-2, 0x1.3d54fa5c1f710p-2, 0x1.432ef2a04e813p-2,
  0x1.49006804009d0p-2, 0x1.4ec9732600269p-2, 0x1.548a2c3add263p-2, 0x1.5a42ab0f4cfe2p-2,
  0x1.5ff3070a793d4p-2, 0x1.659b57303e1f2p-2, 0x1.6b3bb2235943dp-2, 0x1.70d42e2789236p-2,
  0x1.7664e1239dbcfp-2, 0x1.7bede0a37afbfp-2, 0x1.816f41da0d495p-2, 0x1.86e919a330ba1p-2,
  0x1.8c5b7c858b48bp-2, 0x1.91c67eb45a83ep-2, 0x1.972a341135159p-2, 0x1.9c86b02dc0862p-2,
  0x1.a1dc064d5b995p-2, 0x1.a72a4966bd9e9p-2, 0x1.ac718c258b0e5p-2, 0x1.b1b1e0ebdfc5ap-2,
  0x1.b6eb59d3cf35cp-2, 0x1.bc1e08b0dad0ap-2, 0x1.c149ff115f027p-2, 0x1.c66f4e3ff6ff9p-2,
  0x1.cb8e0744d7acap-2, 0x1.d0a63ae721e64p-2, 0x1.d5b7f9ae2c684p-2, 0x1.dac353e2c5955p-2,
  0x1.dfc859906d5b5p-2, 0x1.e4c71a8687704p-2, 0x1.e9bfa659861f5p-2, 0x1.eeb20c640ddf3p-2,
  0x1.f39e5bc811e5dp-2, 0x1.f884a36fe9ec1p-2, 0x1.fd64f20f61571p-2, 0x1.011fab125ff8ap-1,
  0x1.0389eefce633cp-1, 0x1.05f14bd26459cp-1, 0x1.0855c884b450ep-1, 0x1.0ab76bece14d2p-1,
  0x1.0d163ccb9d6b8p-1, 0x1.0f7241c9b497dp-1, 0x1.11cb81787ccf8p-1, 0x1.1422025243d45p-1,
  0x1.1675cababa60ep-1, 0x1.18c6e0ff5cf07p-1, 0x1.1b154b57da29ep-1, 0x1.1d610fe677003p-1,
  0x1.1faa34b87094cp-1, 0x1.21f0bfc65beecp-1, 0x1.2434b6f483934p-1, 0x1.26762013430e0p-1,
  0x1.28b500df60783p-1, 0x1.2af15f02640acp-1, 0x1.2d2b4012edc9dp-1, 0x1.2f62a99509546p-1,
  0x1.3197a0fa7fe6ap-1, 0x1.33ca2ba328994p-1, 0x1.35fa4edd36ea0p-1, 0x1.38280fe58797fp-1,
  0x1.3a5373e7ebdf9p-1, 0x1.3c7c7fff73206p-1, 0x1.3ea33936b2f5bp-1, 0x1.40c7a4880dceap-1,
  0x1.42e9c6ddf80bfp-1, 0x1.4509a5133bb0ap-1, 0x1.472743f33aaadp-1, 0x1.4942a83a2fc07p-1,
  0x1.4b5bd6956e273p-1, 0x1.4d72d3a39fd01p-1, 0x1.4f87a3f5026e9p-1, 0x1.519a4c0ba3446p-1,
  0x1.53aad05b99b7cp-1, 0x1.55b9354b40bcep-1, 0x1.57c57f336f191p-1, 0x1.59cfb25fae87fp-1,
  0x1.5bd7d30e71c73p-1, 0x1.5ddde57149923p-1, 0x1.5fe1edad18919p-1, 0x1.61e3efda46467p-1
};

inline std::uint64_t Bits(double x)
{
  std::uint64_t u;
  std::memcpy(&u, &x, sizeof(u));
  return u;
}
inline double FromBits(std::uint64_t u)
{
  double x;
  std::memcpy(&x, &u, sizeof(x));
  return x;
}

/// exp(x): x = (32 k + j) ln2/32 + r, |r| <= ln2/64, degree-5 Taylor (error 2e-15 relative).
/// Underflows to 0 below -708, NaN stays NaN.
TETRACAST_INLINE double Exp(double x)
{
  if (!(x > -708.0))
  {
    return x != x ? x : 0.0;
  }
  if (x > 709.0)
  {
    return std::numeric_limits<double>::infinity();
  }
  constexpr double Shift = 0x1.8p52;
  constexpr double InvLn2x32 = 0x1.71547652b82fep+5;
  // Cody-Waite split of ln2/32: the high part has trailing zeros, so kd * hi is exact.
  constexpr double Ln2HiDiv32 = 6.93147180369123816490e-01 / 32.0;
  constexpr double Ln2LoDiv32 = 1.90821492927058770002e-10 / 32.0;
  const double kshift = x * InvLn2x32 + Shift;
  const double kd = kshift - Shift;
  const std::int64_t k = static_cast<std::int64_t>(Bits(kshift) & 0xFFFFFFFFull) -
    static_cast<std::int64_t>(0x80000000ll);
  const double r = (x - kd * Ln2HiDiv32) - kd * Ln2LoDiv32;
  const double p =
    1.0 + r * (1.0 + r * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0)))));
  const std::int64_t j = k & 31;
  const std::int64_t e = (k - j) >> 5; // exact: k - j is a multiple of 32
  const double scale = FromBits(Bits(Exp2Table[j]) + (static_cast<std::uint64_t>(e) << 52));
  return scale * p;
}

/// exp(-T) for 0 <= T <= 1/8 (shallow pieces): degree-8 Taylor, relative error below 4e-14,
/// without the range reduction of Exp().
TETRACAST_INLINE double ExpNegSmall(double T)
{
  // Estrin's scheme: the same polynomial with a dependency chain of about 5 operations
  // instead of 16 (Horner), which the walk's next step does not have to wait for.
  const double T2 = T * T, T4 = T2 * T2;
  const double q0 = 1.0 - T, q1 = 1.0 / 2.0 - T * (1.0 / 6.0);
  const double q2 = 1.0 / 24.0 - T * (1.0 / 120.0), q3 = 1.0 / 720.0 - T * (1.0 / 5040.0);
  return (q0 + T2 * q1) + T4 * ((q2 + T2 * q3) + T4 * (1.0 / 40320.0));
}

/// log(x) for finite x > 0 (normal numbers): table of 128 mantissa intervals, log1p series of
/// degree 7 on |r| < 2^-8. Non-positive, denormal or non-finite input falls back to libm.
TETRACAST_INLINE double Log(double x)
{
  const std::uint64_t u = Bits(x);
  const std::uint64_t ex = u >> 52;
  if (ex == 0 || ex >= 0x7FF)
  {
    return std::log(x);
  }
  auto log1pSeries = [](double r)
  {
    return r *
      (1.0 +
        r *
          (-0.5 +
            r * (1.0 / 3.0 + r * (-0.25 + r * (0.2 + r * (-1.0 / 6.0 + r * (1.0 / 7.0)))))));
  };
  // Near 1 the series on the exact difference keeps full relative precision (no cancellation
  // between the exponent and table terms).
  const double d1 = x - 1.0;
  if (std::fabs(d1) < 0x1p-8)
  {
    return log1pSeries(d1);
  }
  const std::int64_t e = static_cast<std::int64_t>(ex) - 1023;
  const int j = static_cast<int>((u >> 45) & 127);
  const double m = FromBits((u & 0x000FFFFFFFFFFFFFull) | 0x3FF0000000000000ull);
  constexpr double Ln2 = 0x1.62e42fefa39efp-1;
  return static_cast<double>(e) * Ln2 + (LogC[j] + log1pSeries(m * LogInvC[j] - 1.0));
}
} // namespace fastmath

/// Opacities are clamped below 1 so that the exponential convention stays finite: alpha = 1
/// over one unit distance becomes an optical depth of about 20.7 per unit.
constexpr double MaxAlpha = 1.0 - 1e-9;

/// Optical depth up to which EmissionE() uses its second-order series (no exponential).
constexpr double FastEmissionDepth = 0.125;
static_assert(FastEmissionDepth <= 0.125, "the fast path uses fastmath::ExpNegSmall()");

/// E for constant extinction: (1 - e^-T) / T, written so that 1 - E keeps its precision.
inline double ConstantE(double T, double e)
{
  return T < 1e-3 ? 1.0 - T * (0.5 - T * (1.0 / 6.0 - T * (1.0 / 24.0))) : (1.0 - e) / T;
}
inline double ConstantE(double T)
{
  return ConstantE(T, fastmath::Exp(-T));
}

/// Opacity 1 - e^-T of optical depth @a T with its exponential @a e = e^-T: the series below
/// 1e-3 keeps the relative precision that 1 - e loses there.
inline double OpacityOf(double T, double e)
{
  return T < 1e-3 ? T * (1.0 - T * (0.5 - T * (1.0 / 6.0 - T * (1.0 / 24.0)))) : 1.0 - e;
}

/// The colour and opacity functions merged onto one sorted node list. Interval 0 is left of
/// the first node, interval k in 1..n-1 spans [X[k-1], X[k]], interval n is right of the last
/// node; each interval stores both end values, so steps at nodes are represented exactly.
struct PreparedTF
{
  struct Interval
  {
    /// u = ((s - X0) * Pre) * InvDX. Pre is 1, or 2^600 for node spacings so small (below
    /// ~5.6e-309, denormal) that 1 / spacing overflows: the power of two keeps u exact.
    double X0, Pre, InvDX;
    double A0, DA; ///< alpha(s) = A0 + DA * u
    double C0[3], DC[3];
    bool Transparent; ///< alpha is 0 over the whole interval: nothing to integrate
  };
  std::vector<double> X;
  std::vector<Interval> Iv;
  double InvUnit = 1.0;
  double UnitDistance = 1.0;
  double MinSpacing = 0.0; ///< smallest node spacing (Reference sub-stepping)
  bool Exponential = true;

  /// Lookup table: extinction and colour sampled at LutN + 1 equidistant scalars over
  /// [X.front(), X.back()], each entry {tau, r, g, b, d, dr, dg, db} (value and difference to
  /// the next sample; d is dtau for the linear convention, dbeta / beta for the exponential
  /// one, see TableTau) so that one lookup touches one cache line. Outside the
  /// node range the end intervals' constants are used directly. Empty for a single node.
  static constexpr int LutN = 2048;
  std::vector<double> Lut;
  /// 1 for the bins that hold a node (or touch one within rounding): there the lookup is
  /// exact (node search, Eval, Tau) instead of blending two intervals.
  std::vector<std::uint8_t> LutMixed;
  double LutLo = 0.0, LutHi = 0.0, LutScale = 0.0;
  double LoTau = 0.0, HiTau = 0.0, LoC[3] = { 0.0, 0.0, 0.0 }, HiC[3] = { 0.0, 0.0, 0.0 };

  bool Prepare(const TransferFunction& tf, std::string& error);

  /// TransferFunction's gradient opacity, when it is set and not 1 everywhere.
  bool GradientOpacity = false;
  std::vector<double> GradientX;
  std::vector<float> GradientY;
  bool ClampGradient = true;
  double GradientScale = 1.0, GradientMax = 0.0;
  /// The opacity factor in [0, 1] for gradient magnitude @a g (before the scale and the clamp;
  /// NaN counts as 0).
  double GradientFactor(double g) const;

  /// Number of intervals Iv[0..k) that are not Transparent, for k = 0..Iv.size(): with it
  /// TransparentOver() is two binary searches.
  std::vector<int> OpaquePrefix() const;
  /// True when the opacity is zero over the whole closed scalar range [lo, hi] (conservative at
  /// nodes: both intervals next to a node that lo or hi hits must be transparent).
  bool TransparentOver(double lo, double hi, const std::vector<int>& prefix) const
  {
    const auto first = this->X.begin(), last = this->X.end();
    const int k0 = static_cast<int>(std::lower_bound(first, last, lo) - first);
    const int k1 = static_cast<int>(std::upper_bound(first, last, hi) - first);
    return prefix[k1 + 1] - prefix[k0] == 0;
  }

  /// Extinction at fraction @a w of the table bin @a e: linear for the linear convention;
  /// for the exponential one -ln(beta) with beta linear, i.e. tau_i - ln(1 + w q) / unit,
  /// the logarithm by its series (|w q| <= 1/64: relative error below 1e-12).
  /// Not @a Accurate (the trapezoid rule): first order in w q, off by about (w q)^2 / 2 / unit
  /// (|q| <= 1/64), far below the rule's own error.
  template<bool Accurate = true>
  TETRACAST_INLINE double TableTau(const double* e, double w) const
  {
    if (!this->Exponential)
    {
      return e[0] + w * e[4];
    }
    const double z = w * e[4];
    if (!Accurate)
    {
      return std::max(0.0, e[0] - z * this->InvUnit);
    }
    // ln(1 + z) to degree 6, in Estrin's form (a short dependency chain, see ExpNegSmall).
    const double z2 = z * z;
    const double l1p = z *
      ((1.0 - z * (1.0 / 2.0)) +
        z2 * ((1.0 / 3.0 - z * (1.0 / 4.0)) + z2 * (1.0 / 5.0 - z * (1.0 / 6.0))));
    return std::max(0.0, e[0] - l1p * this->InvUnit);
  }

  /// Extinction and colour at @a s from the table (linear between samples): the paper's
  /// trapezoid rule needs only these at the faces, without a logarithm per face.
  template<bool Accurate = true>
  TETRACAST_INLINE void LookUp(double s, double& tau, double c[3]) const
  {
    if (this->Lut.empty())
    {
      double a;
      this->Eval(s, a, c);
      tau = this->Tau(a);
      return;
    }
    if (s < this->LutLo || s > this->LutHi)
    {
      const bool lo = s < this->LutLo;
      tau = lo ? this->LoTau : this->HiTau;
      const double* cc = lo ? this->LoC : this->HiC;
      c[0] = cc[0];
      c[1] = cc[1];
      c[2] = cc[2];
      return;
    }
    const double u = (s - this->LutLo) * this->LutScale;
    int i = static_cast<int>(u);
    i = i < LutN - 1 ? i : LutN - 1;
    if (this->LutMixed[i])
    {
      double a;
      this->Eval(s, a, c);
      tau = this->Tau(a);
      return;
    }
    const double w = u - i;
    const double* e = this->Lut.data() + 8 * static_cast<std::size_t>(i);
    tau = this->TableTau<Accurate>(e, w);
    c[0] = e[1] + w * e[5];
    c[1] = e[2] + w * e[6];
    c[2] = e[3] + w * e[7];
  }

  int Locate(double s) const
  {
    const int n = static_cast<int>(this->X.size());
    int k = static_cast<int>(std::upper_bound(this->X.begin(), this->X.end(), s) - this->X.begin());
    if (k == n && n >= 2 && s == this->X[n - 1])
    {
      k = n - 1;
    }
    return k;
  }

  /// Locate() starting from a guess: the scalar changes little from one face to the next, so
  /// the interval of the previous face value usually holds the next one (O(1)); otherwise, and
  /// for the special cases at the last node, the binary search decides.
  int LocateFrom(int k, double s) const
  {
    const int n = static_cast<int>(this->X.size());
    if (k > 0 && k < n - 1)
    {
      const double* x = this->X.data();
      if (x[k - 1] <= s && s < x[k])
      {
        return k;
      }
    }
    return this->Locate(s);
  }

  TETRACAST_INLINE void Eval(int k, double s, double& a, double c[3]) const
  {
    const Interval& iv = this->Iv[k];
    double u = ((s - iv.X0) * iv.Pre) * iv.InvDX;
    u = u < 0.0 ? 0.0 : (u > 1.0 ? 1.0 : u);
    a = iv.A0 + iv.DA * u;
    c[0] = iv.C0[0] + iv.DC[0] * u;
    c[1] = iv.C0[1] + iv.DC[1] * u;
    c[2] = iv.C0[2] + iv.DC[2] * u;
  }

  void Eval(double s, double& a, double c[3]) const { this->Eval(this->Locate(s), s, a, c); }

  /// Extinction per unit length for opacity @a a (DESIGN.md opacity convention).
  TETRACAST_INLINE double Tau(double a) const
  {
    if (this->Exponential)
    {
      return -fastmath::Log(1.0 - std::min(a, MaxAlpha)) * this->InvUnit;
    }
    return a * this->InvUnit;
  }

  /// Mean extinction over a piece on which alpha is linear from @a aa to @a ab. Linear
  /// convention: exact average. Exponential: closed form of int -ln(1 - alpha), with a series
  /// in (beta1 - beta0) / (beta1 + beta0) where the closed form cancels.
  double MeanTau(double aa, double ab) const
  {
    if (!this->Exponential)
    {
      return 0.5 * (aa + ab) * this->InvUnit;
    }
    aa = std::min(aa, MaxAlpha);
    ab = std::min(ab, MaxAlpha);
    const double ba = 1.0 - aa, bb = 1.0 - ab;
    const double x = (bb - ba) / (bb + ba);
    if (std::fabs(x) < 0.05)
    {
      const double x2 = x * x;
      const double r =
        -fastmath::Log(1.0 - 0.5 * (aa + ab)) + x2 * (1.0 / 6.0 + x2 * (1.0 / 20.0 + x2 * (1.0 / 42.0)));
      return r * this->InvUnit;
    }
    const double r = 1.0 - (bb * fastmath::Log(bb) - ba * fastmath::Log(ba)) / (bb - ba);
    return r * this->InvUnit;
  }

  /// Mean extinction from the end extinctions @a ta, tb (per unit length) of a piece with
  /// alpha linear from @a aa to @a ab: the trapezoid value minus the exact convexity correction
  /// sum x^2k / (2k+1), x = (beta1 - beta0) / (beta1 + beta0), for the exponential convention;
  /// no logarithm beyond those of the end values. Far from constant it uses MeanTau().
  TETRACAST_INLINE double MeanTauFromEnds(double aa, double ab, double ta, double tb) const
  {
    if (!this->Exponential)
    {
      return 0.5 * (ta + tb);
    }
    const double ba = 1.0 - std::min(aa, MaxAlpha), bb = 1.0 - std::min(ab, MaxAlpha);
    const double x = (bb - ba) / (bb + ba);
    if (std::fabs(x) >= 0.05)
    {
      return this->MeanTau(aa, ab);
    }
    const double x2 = x * x;
    const double corr = x2 * (1.0 / 3.0 + x2 * (1.0 / 5.0 + x2 * (1.0 / 7.0 + x2 * (1.0 / 9.0))));
    return std::max(0.0, 0.5 * (ta + tb) - corr * this->InvUnit);
  }

  /**
   * E = int_0^1 exp(-T(u)) du for a (sub-)piece of length @a len with end extinctions @a ta,
   * @a tb and exact mean @a tm (T = len tm). Where the extinction varies, emission is weighted
   * towards the denser end: the extinction profile is taken as the quadratic with these end
   * values and this mean (exact for the linear convention), and E follows from two-point
   * Gauss-Legendre, accurate to about T^4 / 4000 for the bounded sub-piece depths used here.
   * When that weighting cannot matter (@a dc: largest colour change across the piece) or the
   * piece is very deep (emission at its front), the constant-extinction value is used.
   */
  TETRACAST_INLINE double EmissionE(double aa,
    double ab,
    double ta,
    double tb,
    double tm,
    double len,
    double dc,
    double e) const
  {
    const double T = len * tm;
    if (T * dc < 2e-4 || T > 4.0 || std::fabs(tb - ta) <= 1e-6 * (ta + tb))
    {
      return ConstantE(T, e);
    }
    constexpr double g0 = 0.21132486540518711775, g1 = 0.78867513459481288225;
    if (this->Exponential && std::fabs(ab - aa) > 0.05 * (2.0 - aa - ab))
    {
      // Strongly varying -ln(1 - alpha) (a spike): exact partial depths at the Gauss nodes.
      const double da = ab - aa;
      const double T0 = len * g0 * this->MeanTau(aa, aa + da * g0);
      const double T1 = len * g1 * this->MeanTau(aa, aa + da * g1);
      return 0.5 * (fastmath::Exp(-T0) + fastmath::Exp(-T1));
    }
    if (T <= FastEmissionDepth)
    {
      // Shallow piece: the moments of the depth profile to second order instead of two
      // exponentials. With d = tb - ta, E - ConstantE(T) = len d / 12 - len^2 (ta d / 24 +
      // d^2 / 60) + O(T^2 len |d|) for a linear extinction profile; the quadratic part k of
      // the profile (below) cancels to first order. For T <= 1/8 the neglected term is
      // estimated below 1e-3 of the piece's emission.
      const double dt = tb - ta;
      const double L = len;
      return ConstantE(T, e) + L * dt * (1.0 / 12.0) -
        L * L * (ta * dt * (1.0 / 24.0) + dt * dt * (1.0 / 60.0));
    }
    const double k = 6.0 * (tm - 0.5 * (ta + tb));
    auto depth = [&](double u)
    { return len * u * (ta + 0.5 * (tb - ta) * u + k * (0.5 * u - u * u / 3.0)); };
    return 0.5 * (fastmath::Exp(-depth(g0)) + fastmath::Exp(-depth(g1)));
  }
};

/// Running front-to-back state: premultiplied colour and transmittance.
struct RayAccum
{
  double R = 0.0, G = 0.0, B = 0.0;
  double Transmittance = 1.0;
};

/**
 * Emission of a sub-piece with colour linear from @a ca to @a cb and optical depth T(u),
 * u in [0,1], T(1) = @a T. With W = 1 - e^-T and E = int_0^1 e^-T(u) du, integration by parts
 * gives C = int c dW = ca (1 - E) + cb (E - e^-T) exactly; both weights are non-negative and sum
 * to the opacity W. @a e = e^-T is passed in (the caller needs it for E as well); @a E comes
 * from EmissionE() or, for constant extinction, from ConstantE().
 */
TETRACAST_INLINE void EmitLinear(
  RayAccum& acc, double T, double e, double E, const double ca[3], const double cb[3])
{
  const double W = OpacityOf(T, e);
  const double oneMinusE = std::min(W, std::max(0.0, 1.0 - E));
  const double wa = oneMinusE * acc.Transmittance;
  const double wb = (W - oneMinusE) * acc.Transmittance;
  acc.R += wa * ca[0] + wb * cb[0];
  acc.G += wa * ca[1] + wb * cb[1];
  acc.B += wa * ca[2] + wb * cb[2];
  acc.Transmittance *= e;
}

/// Emission of a homogeneous step of optical depth @a T and colour @a c.
TETRACAST_INLINE void EmitConstant(RayAccum& acc, double T, const double c[3])
{
  const double e = T <= 0.125 ? fastmath::ExpNegSmall(T) : fastmath::Exp(-T);
  const double W = OpacityOf(T, e) * acc.Transmittance;
  acc.R += W * c[0];
  acc.G += W * c[1];
  acc.B += W * c[2];
  acc.Transmittance *= e;
}

/// Shading parameters resolved per ray (the view direction changes per ray in perspective).
struct RayShader
{
  double Ambient = 0.0, Diffuse = 1.0, Specular = 0.0, Power = 1.0;
  int NumLights = 0;
  const double* LightDir = nullptr;   ///< 3 per light, unit, towards the light
  const double* LightColor = nullptr; ///< 3 per light
  double View[3] = { 0.0, 0.0, 1.0 }; ///< unit, from the sample towards the eye
  /// Maps gradients of the mesh's coordinates to the lighting's (row-major 3x3, the inverse
  /// transpose of RenderSettings::MeshToWorld); null: the same coordinates.
  const double* NormalMatrix = nullptr;
  double Half[3 * 8];                 ///< Blinn half vectors for up to 8 lights
  double HeadDir[3];

  void SetView(const double d[3])
  {
    this->View[0] = -d[0];
    this->View[1] = -d[1];
    this->View[2] = -d[2];
    const double* ld = this->NumLights > 0 ? this->LightDir : this->View;
    const int nl = this->NumLights > 0 ? this->NumLights : 1;
    for (int l = 0; l < nl; ++l)
    {
      double h[3] = {
        ld[3 * l] + this->View[0], ld[3 * l + 1] + this->View[1], ld[3 * l + 2] + this->View[2]
      };
      const double len = std::sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
      for (int k = 0; k < 3; ++k)
      {
        this->Half[3 * l + k] = len > 0.0 ? h[k] / len : this->View[k];
      }
    }
  }

  /// Two-sided Blinn-Phong with VTK's ambient/diffuse/specular weights; a zero or non-finite
  /// gradient shades as a surface facing the viewer, so no NaN can appear.
  /// The lighting at gradient @a g, which does not depend on the colour: diffuse and specular
  /// sums over the lights. Sub-pieces shade both end colours with one call.
  void Light(const double gIn[3], double diff[3], double spec[3]) const
  {
    double n[3], gw[3];
    const double* g = gIn;
    if (this->NormalMatrix)
    {
      const double* m = this->NormalMatrix;
      for (int r = 0; r < 3; ++r)
      {
        gw[r] = m[3 * r] * gIn[0] + m[3 * r + 1] * gIn[1] + m[3 * r + 2] * gIn[2];
      }
      g = gw;
    }
    const double len = std::sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
    if (len > 0.0 && std::isfinite(len))
    {
      n[0] = g[0] / len;
      n[1] = g[1] / len;
      n[2] = g[2] / len;
    }
    else
    {
      n[0] = this->View[0];
      n[1] = this->View[1];
      n[2] = this->View[2];
    }
    if (n[0] * this->View[0] + n[1] * this->View[1] + n[2] * this->View[2] < 0.0)
    {
      n[0] = -n[0];
      n[1] = -n[1];
      n[2] = -n[2];
    }
    diff[0] = diff[1] = diff[2] = 0.0;
    spec[0] = spec[1] = spec[2] = 0.0;
    static const double white[3] = { 1.0, 1.0, 1.0 };
    const int nl = this->NumLights > 0 ? this->NumLights : 1;
    const double* ld = this->NumLights > 0 ? this->LightDir : this->View;
    const double* lc = this->NumLights > 0 ? this->LightColor : white;
    for (int l = 0; l < nl; ++l)
    {
      const double nl_ = n[0] * ld[3 * l] + n[1] * ld[3 * l + 1] + n[2] * ld[3 * l + 2];
      const double nh =
        n[0] * this->Half[3 * l] + n[1] * this->Half[3 * l + 1] + n[2] * this->Half[3 * l + 2];
      const double dterm = nl_ > 0.0 ? nl_ : 0.0;
      // nh^Power as exp(Power ln nh): the libm pow was a fifth of a shaded render's
      // instructions (callgrind); nh <= 1 (unit vectors), so the result is in [0, 1].
      const double sterm = (this->Specular != 0.0 && nh > 0.0 && nl_ > 0.0)
        ? fastmath::Exp(this->Power * fastmath::Log(std::min(1.0, nh)))
        : 0.0;
      for (int k = 0; k < 3; ++k)
      {
        diff[k] += lc[3 * l + k] * dterm;
        spec[k] += lc[3 * l + k] * sterm;
      }
    }
  }

  /// Colour @a c lit by Light()'s sums.
  void Apply(const double diff[3], const double spec[3], const double c[3], double out[3]) const
  {
    for (int k = 0; k < 3; ++k)
    {
      const double v = c[k] * (this->Ambient + this->Diffuse * diff[k]) + this->Specular * spec[k];
      out[k] = v < 0.0 ? 0.0 : (v > 1.0 ? 1.0 : v);
    }
  }

  void Shade(const double g[3], const double c[3], double out[3]) const
  {
    double diff[3], spec[3];
    this->Light(g, diff, spec);
    this->Apply(diff, spec, c, out);
  }

};

} // namespace tetracast

#endif
