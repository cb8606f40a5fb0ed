// SPDX-License-Identifier: BSD-3-Clause
#include "L2Fit.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <new>

#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace tetracast
{
namespace detail
{

//------------------------------------------------------------------------------------------------
void* AllocateLarge(std::size_t bytes)
{
#if defined(__linux__)
  if (bytes >= HugeBlockBytes)
  {
    // Whole 2 MB pages: a huge page needs its aligned 2 MB inside the advised range, so the
    // block is rounded up (otherwise a block below 4 MB, or the tail of any, gets none).
    constexpr std::size_t huge = std::size_t(2) << 20;
    const std::size_t rounded = (bytes + huge - 1) / huge * huge;
    void* p = nullptr;
    if (posix_memalign(&p, huge, rounded) != 0 || !p)
    {
      throw std::bad_alloc();
    }
    madvise(p, rounded, MADV_HUGEPAGE); // advice only: errors ignored
    return p;
  }
#endif
  return ::operator new(bytes);
}

void FreeLarge(void* p, std::size_t bytes)
{
#if defined(__linux__)
  if (bytes >= HugeBlockBytes)
  {
    std::free(p);
    return;
  }
#endif
  ::operator delete(p);
}

//------------------------------------------------------------------------------------------------
void RunFor(const ParallelFor& pf,
  std::int64_t n,
  std::int64_t grain,
  const std::function<void(std::int64_t, std::int64_t)>& body)
{
  if (n <= 0)
  {
    return;
  }
  if (pf)
  {
    pf(n, grain, body);
  }
  else
  {
    body(0, n);
  }
}

double DeterministicSum(const ParallelFor& pf,
  std::int64_t n,
  const std::function<double(std::int64_t)>& term)
{
  const std::int64_t nb = (n + DetBlock - 1) / DetBlock;
  std::vector<double> part(static_cast<std::size_t>(nb), 0.0);
  RunFor(pf,
    nb,
    1,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t blk = b; blk < e; ++blk)
      {
        const std::int64_t i1 = std::min(n, (blk + 1) * DetBlock);
        double s = 0.0;
        for (std::int64_t i = blk * DetBlock; i < i1; ++i)
        {
          s += term(i);
        }
        part[blk] = s;
      }
    });
  double s = 0.0;
  for (double p : part)
  {
    s += p;
  }
  return s;
}

//------------------------------------------------------------------------------------------------
namespace
{
/// Cholesky solve of a 3x3 SPD system (packed xx xy xz yy yz zz). False if not positive.
bool Solve3(const double A[6], const double r[3], double y[3])
{
  const double l00 = A[0];
  if (!(l00 > 0.0))
  {
    return false;
  }
  const double L00 = std::sqrt(l00);
  const double L10 = A[1] / L00;
  const double L20 = A[2] / L00;
  const double d1 = A[3] - L10 * L10;
  if (!(d1 > 0.0))
  {
    return false;
  }
  const double L11 = std::sqrt(d1);
  const double L21 = (A[4] - L20 * L10) / L11;
  const double d2 = A[5] - L20 * L20 - L21 * L21;
  if (!(d2 > 0.0))
  {
    return false;
  }
  const double L22 = std::sqrt(d2);
  const double z0 = r[0] / L00;
  const double z1 = (r[1] - L10 * z0) / L11;
  const double z2 = (r[2] - L20 * z0 - L21 * z1) / L22;
  y[2] = z2 / L22;
  y[1] = (z1 - L21 * y[2]) / L11;
  y[0] = (z0 - L10 * y[1] - L20 * y[2]) / L00;
  return true;
}
} // namespace

double LocalBestFitSSE(const Moments& m)
{
  if (m.N < 2.0)
  {
    return 0.0;
  }
  const double n = m.N;
  const double xb[3] = { m.S[0] / n, m.S[1] / n, m.S[2] / n };
  const double fb = m.F / n;
  const double q = m.FF - n * fb * fb;
  if (!(q > 0.0))
  {
    return 0.0;
  }
  double C[6] = { m.Sxx[0] - n * xb[0] * xb[0],
    m.Sxx[1] - n * xb[0] * xb[1],
    m.Sxx[2] - n * xb[0] * xb[2],
    m.Sxx[3] - n * xb[1] * xb[1],
    m.Sxx[4] - n * xb[1] * xb[2],
    m.Sxx[5] - n * xb[2] * xb[2] };
  const double r[3] = {
    m.FX[0] - n * xb[0] * fb, m.FX[1] - n * xb[1] * fb, m.FX[2] - n * xb[2] * fb
  };
  const double tr = C[0] + C[3] + C[5];
  if (!(tr > 0.0))
  {
    return q;
  }
  // A small ridge keeps voxel sets that are (nearly) planar or collinear solvable; it only
  // makes the estimate slightly pessimistic there.
  const double reg = 1e-9 * tr;
  C[0] += reg;
  C[3] += reg;
  C[5] += reg;
  double y[3];
  if (!Solve3(C, r, y))
  {
    return q;
  }
  const double sse = q - (r[0] * y[0] + r[1] * y[1] + r[2] * y[2]);
  return std::min(q, std::max(0.0, sse));
}

bool ElementSystem(const Moments& m, const double* const P[4], double M[10], double B[4], double& C)
{
  std::fill(M, M + 10, 0.0);
  std::fill(B, B + 4, 0.0);
  C = m.FF;
  // Edge matrix E = [P1-P0, P2-P0, P3-P0] (columns); lambda_(1..3) = E^-1 q, q = x - P0.
  double E[3][3];
  for (int c = 0; c < 3; ++c)
  {
    for (int r = 0; r < 3; ++r)
    {
      E[r][c] = P[c + 1][r] - P[0][r];
    }
  }
  const double det = E[0][0] * (E[1][1] * E[2][2] - E[1][2] * E[2][1]) -
    E[0][1] * (E[1][0] * E[2][2] - E[1][2] * E[2][0]) +
    E[0][2] * (E[1][0] * E[2][1] - E[1][1] * E[2][0]);
  if (!(std::fabs(det) > 0.0) || !std::isfinite(det))
  {
    return false;
  }
  const double id = 1.0 / det;
  double R[3][3]; // inverse rows
  R[0][0] = (E[1][1] * E[2][2] - E[1][2] * E[2][1]) * id;
  R[0][1] = (E[0][2] * E[2][1] - E[0][1] * E[2][2]) * id;
  R[0][2] = (E[0][1] * E[1][2] - E[0][2] * E[1][1]) * id;
  R[1][0] = (E[1][2] * E[2][0] - E[1][0] * E[2][2]) * id;
  R[1][1] = (E[0][0] * E[2][2] - E[0][2] * E[2][0]) * id;
  R[1][2] = (E[0][2] * E[1][0] - E[0][0] * E[1][2]) * id;
  R[2][0] = (E[1][0] * E[2][1] - E[1][1] * E[2][0]) * id;
  R[2][1] = (E[0][1] * E[2][0] - E[0][0] * E[2][1]) * id;
  R[2][2] = (E[0][0] * E[1][1] - E[0][1] * E[1][0]) * id;
  // lambda_i = H_i . (q, 1)
  double H[4][4];
  for (int a = 0; a < 3; ++a)
  {
    H[0][a] = -(R[0][a] + R[1][a] + R[2][a]);
    for (int i = 0; i < 3; ++i)
    {
      H[i + 1][a] = R[i][a];
    }
  }
  H[0][3] = 1.0;
  H[1][3] = H[2][3] = H[3][3] = 0.0;
  // S4 = sum (q,1)(q,1)^T, T4 = sum f (q,1)
  const double S4[4][4] = { { m.Sxx[0], m.Sxx[1], m.Sxx[2], m.S[0] },
    { m.Sxx[1], m.Sxx[3], m.Sxx[4], m.S[1] },
    { m.Sxx[2], m.Sxx[4], m.Sxx[5], m.S[2] },
    { m.S[0], m.S[1], m.S[2], m.N } };
  const double T4[4] = { m.FX[0], m.FX[1], m.FX[2], m.F };
  double SH[4][4]; // S4 * H_j
  for (int j = 0; j < 4; ++j)
  {
    for (int r = 0; r < 4; ++r)
    {
      SH[j][r] = S4[r][0] * H[j][0] + S4[r][1] * H[j][1] + S4[r][2] * H[j][2] + S4[r][3] * H[j][3];
    }
  }
  int idx = 0;
  for (int i = 0; i < 4; ++i)
  {
    for (int j = i; j < 4; ++j)
    {
      M[idx++] = H[i][0] * SH[j][0] + H[i][1] * SH[j][1] + H[i][2] * SH[j][2] + H[i][3] * SH[j][3];
    }
    B[i] = H[i][0] * T4[0] + H[i][1] * T4[1] + H[i][2] * T4[2] + H[i][3] * T4[3];
  }
  return true;
}

bool BarycentricMap(const double* const P[4], double R[12])
{
  double E[3][3];
  for (int c = 0; c < 3; ++c)
  {
    for (int r = 0; r < 3; ++r)
    {
      E[r][c] = P[c + 1][r] - P[0][r];
    }
  }
  const double det = E[0][0] * (E[1][1] * E[2][2] - E[1][2] * E[2][1]) -
    E[0][1] * (E[1][0] * E[2][2] - E[1][2] * E[2][0]) +
    E[0][2] * (E[1][0] * E[2][1] - E[1][1] * E[2][0]);
  const bool ok = std::fabs(det) > 0.0 && std::isfinite(det);
  const double id = ok ? 1.0 / det : 0.0;
  R[0] = (E[1][1] * E[2][2] - E[1][2] * E[2][1]) * id;
  R[1] = (E[0][2] * E[2][1] - E[0][1] * E[2][2]) * id;
  R[2] = (E[0][1] * E[1][2] - E[0][2] * E[1][1]) * id;
  R[3] = (E[1][2] * E[2][0] - E[1][0] * E[2][2]) * id;
  R[4] = (E[0][0] * E[2][2] - E[0][2] * E[2][0]) * id;
  R[5] = (E[0][2] * E[1][0] - E[0][0] * E[1][2]) * id;
  R[6] = (E[1][0] * E[2][1] - E[1][1] * E[2][0]) * id;
  R[7] = (E[0][1] * E[2][0] - E[0][0] * E[2][1]) * id;
  R[8] = (E[0][0] * E[1][1] - E[0][1] * E[1][0]) * id;
  R[9] = P[0][0];
  R[10] = P[0][1];
  R[11] = P[0][2];
  return ok;
}

namespace
{
inline int PackedIndex(int i, int j)
{
  static const int Row[4] = { 0, 4, 7, 9 };
  if (i > j)
  {
    std::swap(i, j);
  }
  return Row[i] + (j - i);
}
} // namespace

double CellSSE(const double* M, const double* B, double C, const double u[4])
{
  double s = C;
  for (int i = 0; i < 4; ++i)
  {
    s -= 2.0 * B[i] * u[i];
    for (int j = 0; j < 4; ++j)
    {
      s += u[i] * M[PackedIndex(i, j)] * u[j];
    }
  }
  return std::max(0.0, s);
}

void CellErrors(const LeafMesh& mesh,
  const SystemArray& em,
  const SystemArray& eb,
  const SystemArray& ec,
  const std::vector<double>& u,
  const ParallelFor& pf,
  std::vector<double>& out)
{
  const std::int64_t nt = mesh.NumberOfTets();
  out.resize(nt);
  RunFor(pf,
    nt,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        double ut[4];
        for (int i = 0; i < 4; ++i)
        {
          ut[i] = u[mesh.Tets[4 * t + i]];
        }
        out[t] = CellSSE(&em[10 * t], &eb[4 * t], ec[t], ut);
      }
    });
}

void ComputeElementSystems(std::int64_t nt,
  const std::vector<double>& X,
  const std::function<const std::int32_t*(std::int64_t)>& cellVertices,
  const std::function<const Moments&(std::int64_t)>& cellMoments,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec)
{
  // ElementSystem writes all of M, B and C (zeros for a degenerate cell, C always).
  em.resize(10 * nt);
  eb.resize(4 * nt);
  ec.resize(nt);
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        const std::int32_t* v = cellVertices(t);
        const double* P[4];
        for (int i = 0; i < 4; ++i)
        {
          P[i] = &X[3 * static_cast<std::size_t>(v[i])];
        }
        if (!ElementSystem(cellMoments(t), P, &em[10 * t], &eb[4 * t], ec[t]))
        {
          std::fill(&em[10 * t], &em[10 * t] + 10, 0.0);
          std::fill(&eb[4 * t], &eb[4 * t] + 4, 0.0);
        }
      }
    });
}

void ComputeElementSystems(const LeafMesh& mesh,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec)
{
  ComputeElementSystems(
    mesh.NumberOfTets(),
    mesh.X,
    [&mesh](std::int64_t t) -> const std::int32_t* { return &mesh.Tets[4 * t]; },
    [&mesh](std::int64_t t) -> const Moments& { return mesh.Mom[t]; },
    pf,
    em,
    eb,
    ec);
}

//------------------------------------------------------------------------------------------------
FitStats SolveL2(const LeafMesh& mesh,
  const SystemArray& em,
  const SystemArray& eb,
  const ParallelFor& pf,
  Monitor* mon,
  std::vector<double>& u,
  double tol,
  int maxIterations,
  const std::vector<double>* prior,
  double priorWeight)
{
  FitStats stats;
  const std::int64_t nt = mesh.NumberOfTets();
  const std::int64_t nv = static_cast<std::int64_t>(mesh.X.size() / 3);
  u.resize(nv, 0.0);

  // Vertex -> incident cells (counting sort keeps the cell order, hence a fixed summation order).
  std::vector<std::int64_t> vtStart(nv + 1, 0);
  for (std::int64_t i = 0; i < 4 * nt; ++i)
  {
    ++vtStart[mesh.Tets[i] + 1];
  }
  for (std::int64_t v = 0; v < nv; ++v)
  {
    vtStart[v + 1] += vtStart[v];
  }
  LargeVector<std::int32_t> vtList(4 * nt);
  {
    std::vector<std::int64_t> fill(vtStart.begin(), vtStart.end() - 1);
    for (std::int64_t i = 0; i < 4 * nt; ++i)
    {
      vtList[fill[mesh.Tets[i]]++] = static_cast<std::int32_t>(i); // 4*t + local index
    }
  }

  // CSR pattern: row v holds v and every vertex sharing a cell with it, sorted (an unused
  // vertex gets an identity row). Two passes over the same rows: count, then fill. Duplicates
  // are dropped through a per-thread marker array (all -1 between rows), which in the fill pass
  // also maps a column to its slot; the entries are summed in the same order as ever.
  auto markers = [&]() -> std::vector<std::int32_t>&
  {
    thread_local std::vector<std::int32_t> mark;
    if (mark.size() < static_cast<std::size_t>(nv))
    {
      mark.resize(static_cast<std::size_t>(nv), -1);
    }
    return mark;
  };
  // The thread's markers outlive the call (thread_local): every vertex marked is in buf, and
  // when push_back throws (out of memory) the marks are undone before the exception leaves,
  // so a later reduction in the same process starts from clean markers.
  auto rowVertices = [&](std::int64_t v, std::vector<std::int32_t>& buf, std::int32_t* mark)
  {
    buf.clear();
    try
    {
      for (std::int64_t q = vtStart[v]; q < vtStart[v + 1]; ++q)
      {
        const std::int32_t* tv = &mesh.Tets[4 * (vtList[q] / 4)];
        for (int i = 0; i < 4; ++i)
        {
          if (mark[tv[i]] < 0)
          {
            buf.push_back(tv[i]);
            mark[tv[i]] = 0;
          }
        }
      }
      if (buf.empty())
      {
        buf.push_back(static_cast<std::int32_t>(v));
        mark[v] = 0;
      }
    }
    catch (...)
    {
      for (std::int32_t w : buf)
      {
        mark[w] = -1;
      }
      throw;
    }
    std::sort(buf.begin(), buf.end());
  };
  std::vector<std::int64_t> rowStart(nv + 1, 0);
  std::vector<std::int32_t> rowLen(nv, 0);
  RunFor(pf,
    nv,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      std::vector<std::int32_t> buf;
      std::int32_t* mark = markers().data();
      for (std::int64_t v = b; v < e; ++v)
      {
        rowVertices(v, buf, mark);
        rowLen[v] = static_cast<std::int32_t>(buf.size());
        for (std::int32_t w : buf)
        {
          mark[w] = -1;
        }
      }
    });
  for (std::int64_t v = 0; v < nv; ++v)
  {
    rowStart[v + 1] = rowStart[v] + rowLen[v];
  }
  const std::int64_t nnz = rowStart[nv];
  LargeVector<std::int32_t> col(nnz);
  LargeVector<double> val(nnz, 0.0);
  std::vector<double> rhs(nv, 0.0);
  std::vector<double> diag(nv, 0.0);
  RunFor(pf,
    nv,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      std::vector<std::int32_t> buf;
      std::int32_t* mark = markers().data();
      for (std::int64_t v = b; v < e; ++v)
      {
        rowVertices(v, buf, mark);
        std::copy(buf.begin(), buf.end(), col.begin() + rowStart[v]);
        const std::int32_t len = static_cast<std::int32_t>(buf.size());
        for (std::int32_t q = 0; q < len; ++q)
        {
          mark[buf[q]] = q;
        }
        double* rv = &val[rowStart[v]];
        double bsum = 0.0;
        for (std::int64_t q = vtStart[v]; q < vtStart[v + 1]; ++q)
        {
          const std::int64_t t = vtList[q] / 4;
          const int a = vtList[q] % 4;
          for (int i = 0; i < 4; ++i)
          {
            rv[mark[mesh.Tets[4 * t + i]]] += em[10 * t + PackedIndex(a, i)];
          }
          bsum += eb[4 * t + a];
        }
        rhs[v] = bsum;
        for (std::int32_t w : buf)
        {
          mark[w] = -1;
        }
      }
    });

  // Regularisation scale: the mean data diagonal (deterministic sum).
  const double meanDiag =
    DeterministicSum(pf,
      nv,
      [&](std::int64_t v)
      {
        const std::int32_t* rc = &col[rowStart[v]];
        const std::int64_t len = rowStart[v + 1] - rowStart[v];
        return val[rowStart[v] +
          (std::lower_bound(rc, rc + len, static_cast<std::int32_t>(v)) - rc)];
      }) /
    std::max<std::int64_t>(1, nv);
  const double eps = 1e-6 * (meanDiag > 0.0 ? meanDiag : 1.0);
  RunFor(pf,
    nv,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t v = b; v < e; ++v)
      {
        double* rv = &val[rowStart[v]];
        const std::int32_t* rc = &col[rowStart[v]];
        const std::int64_t len = rowStart[v + 1] - rowStart[v];
        std::int64_t di = 0;
        for (std::int64_t q = 0; q < len; ++q)
        {
          if (rc[q] == v)
          {
            di = q;
          }
          else
          {
            rv[q] -= eps;
          }
        }
        rv[di] += eps * (len - 1) + 1e-4 * eps;
        if (prior && v < static_cast<std::int64_t>(prior->size()) && std::isfinite((*prior)[v]))
        {
          const double mu = priorWeight * (meanDiag > 0.0 ? meanDiag : 1.0);
          rv[di] += mu;
          rhs[v] += mu * (*prior)[v];
        }
        diag[v] = rv[di];
      }
    });

  // Jacobi-preconditioned CG.
  auto matvec = [&](const std::vector<double>& x, std::vector<double>& y)
  {
    RunFor(pf,
      nv,
      2048,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t v = b; v < e; ++v)
        {
          double s = 0.0;
          for (std::int64_t q = rowStart[v]; q < rowStart[v + 1]; ++q)
          {
            s += val[q] * x[col[q]];
          }
          y[v] = s;
        }
      });
  };
  auto dot = [&](const std::vector<double>& x, const std::vector<double>& y)
  { return DeterministicSum(pf, nv, [&](std::int64_t i) { return x[i] * y[i]; }); };
  std::vector<double> r(nv), z(nv), p(nv), q(nv);
  for (std::int64_t v = 0; v < nv; ++v)
  {
    if (!std::isfinite(u[v]))
    {
      u[v] = 0.0;
    }
  }
  matvec(u, q);
  for (std::int64_t v = 0; v < nv; ++v)
  {
    r[v] = rhs[v] - q[v];
    z[v] = r[v] / diag[v];
    p[v] = z[v];
  }
  const double bnorm = std::sqrt(dot(rhs, rhs));
  double rz = dot(r, z);
  double rnorm = std::sqrt(dot(r, r));
  const double stop = tol * (bnorm > 0.0 ? bnorm : 1.0);
  int it = 0;
  while (rnorm > stop && it < maxIterations)
  {
    if (mon && (it & 7) == 0 && mon->Aborted())
    {
      stats.Aborted = true;
      break;
    }
    matvec(p, q);
    const double pq = dot(p, q);
    if (!(pq > 0.0))
    {
      break;
    }
    const double alpha = rz / pq;
    RunFor(pf,
      nv,
      4096,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t v = b; v < e; ++v)
        {
          u[v] += alpha * p[v];
          r[v] -= alpha * q[v];
          z[v] = r[v] / diag[v];
        }
      });
    ++it;
    const double rzNew = dot(r, z);
    rnorm = std::sqrt(dot(r, r));
    const double beta = rzNew / rz;
    rz = rzNew;
    RunFor(pf,
      nv,
      4096,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t v = b; v < e; ++v)
        {
          p[v] = z[v] + beta * p[v];
        }
      });
  }
  stats.Iterations = it;
  stats.RelativeResidual = rnorm / (bnorm > 0.0 ? bnorm : 1.0);
  return stats;
}

} // namespace detail
} // namespace tetracast
