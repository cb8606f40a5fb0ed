// SPDX-License-Identifier: BSD-3-Clause
#include "VertexRelocation.h"

#include "L2Fit.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace tetracast
{
namespace detail
{

double MeanRatio(const double* const P[4])
{
  double e[3][3];
  for (int c = 0; c < 3; ++c)
  {
    for (int r = 0; r < 3; ++r)
    {
      e[c][r] = P[c + 1][r] - P[0][r];
    }
  }
  const double det = e[0][0] * (e[1][1] * e[2][2] - e[1][2] * e[2][1]) -
    e[0][1] * (e[1][0] * e[2][2] - e[1][2] * e[2][0]) +
    e[0][2] * (e[1][0] * e[2][1] - e[1][1] * e[2][0]);
  double l2 = 0.0;
  for (int i = 0; i < 4; ++i)
  {
    for (int j = i + 1; j < 4; ++j)
    {
      for (int a = 0; a < 3; ++a)
      {
        const double d = P[i][a] - P[j][a];
        l2 += d * d;
      }
    }
  }
  if (!(l2 > 0.0))
  {
    return 0.0;
  }
  const double v3 = 0.5 * std::fabs(det); // 3 V
  return 12.0 * std::cbrt(v3 * v3) / l2;
}

namespace
{
double Det(const double* const P[4])
{
  const double a[3] = { P[1][0] - P[0][0], P[1][1] - P[0][1], P[1][2] - P[0][2] };
  const double b[3] = { P[2][0] - P[0][0], P[2][1] - P[0][1], P[2][2] - P[0][2] };
  const double c[3] = { P[3][0] - P[0][0], P[3][1] - P[0][1], P[3][2] - P[0][2] };
  return a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) +
    a[2] * (b[0] * c[1] - b[1] * c[0]);
}

/// Per-thread work space of one vertex star.
struct Star
{
  std::vector<std::int32_t> Cells; ///< star cells
  std::vector<int> Loc;            ///< local index of the vertex in each
  std::vector<double> Sign;        ///< orientation sign of each at the start of the visit
  std::vector<double> R;           ///< barycentric maps, 12 per cell
  std::vector<double> UU;          ///< the cells' vertex values, the moving vertex's set to 0
  std::vector<double> Px, Py, Pz, F; ///< the star's voxels
  std::vector<std::uint32_t> Ids;
  std::vector<std::int32_t> Own, Tmp; ///< local cell of each voxel (current, candidate)
};

struct Context
{
  LeafMesh& Mesh;
  const VoxelSet& Vox;
  std::vector<double>& U;
  const RelocationControl& Ctl;
  std::vector<std::vector<std::uint32_t>> CellVox;
  std::vector<std::int64_t> VtStart;
  std::vector<std::int32_t> VtList; ///< 4*t + local index
  std::vector<double> Q0;           ///< start quality per cell
  double Mu = 0.0;

  Context(LeafMesh& m, const VoxelSet& v, std::vector<double>& u, const RelocationControl& c)
    : Mesh(m)
    , Vox(v)
    , U(u)
    , Ctl(c)
  {
  }

  void Load(std::int64_t v, Star& s) const
  {
    s.Cells.clear();
    s.Loc.clear();
    s.Sign.clear();
    s.Ids.clear();
    for (std::int64_t q = this->VtStart[v]; q < this->VtStart[v + 1]; ++q)
    {
      const std::int32_t t = this->VtList[q] / 4;
      s.Cells.push_back(t);
      s.Loc.push_back(this->VtList[q] % 4);
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = &this->Mesh.X[3 * static_cast<std::size_t>(this->Mesh.Tets[4 * t + i])];
      }
      s.Sign.push_back(Det(P) > 0.0 ? 1.0 : -1.0);
    }
    const std::size_t n = s.Cells.size();
    s.R.resize(12 * n);
    s.UU.resize(4 * n);
    s.Own.clear();
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = s.Cells[k];
      for (int i = 0; i < 4; ++i)
      {
        s.UU[4 * k + i] =
          i == s.Loc[k] ? 0.0 : this->U[static_cast<std::size_t>(this->Mesh.Tets[4 * t + i])];
      }
      for (std::uint32_t id : this->CellVox[t])
      {
        s.Ids.push_back(id);
        s.Own.push_back(static_cast<std::int32_t>(k));
      }
    }
    const std::size_t nv = s.Ids.size();
    s.Px.resize(nv);
    s.Py.resize(nv);
    s.Pz.resize(nv);
    s.F.resize(nv);
    s.Tmp.resize(nv);
    for (std::size_t j = 0; j < nv; ++j)
    {
      int x, y, z;
      this->Vox.Decode(this->Vox.Pos[s.Ids[j]], x, y, z);
      s.Px[j] = x;
      s.Py[j] = y;
      s.Pz[j] = z;
      s.F[j] = this->Vox.Val[s.Ids[j]];
    }
  }

  /// Star error with the vertex at p and its value re-fitted; false if a cell would be invalid.
  /// The voxels' cells go to s.Tmp.
  bool Evaluate(std::int64_t v, const double p[3], Star& s, double& err, double& uStar) const
  {
    const std::size_t n = s.Cells.size();
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = s.Cells[k];
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = i == s.Loc[k]
          ? p
          : &this->Mesh.X[3 * static_cast<std::size_t>(this->Mesh.Tets[4 * t + i])];
      }
      if (!(Det(P) * s.Sign[k] > 0.0) ||
        MeanRatio(P) < this->Ctl.QualityFraction * this->Q0[t])
      {
        return false;
      }
      BarycentricMap(P, &s.R[12 * k]);
    }
    double sll = 0.0, sla = 0.0, saa = 0.0;
    const std::size_t nv = s.Ids.size();
    for (std::size_t j = 0; j < nv; ++j)
    {
      const double x = s.Px[j], y = s.Py[j], z = s.Pz[j];
      auto lambdas = [&](std::size_t k, double l[4])
      {
        const double* R = &s.R[12 * k];
        const double qx = x - R[9], qy = y - R[10], qz = z - R[11];
        l[1] = R[0] * qx + R[1] * qy + R[2] * qz;
        l[2] = R[3] * qx + R[4] * qy + R[5] * qz;
        l[3] = R[6] * qx + R[7] * qy + R[8] * qz;
        l[0] = 1.0 - l[1] - l[2] - l[3];
        return std::min(std::min(l[0], l[1]), std::min(l[2], l[3]));
      };
      double l[4];
      std::size_t k = static_cast<std::size_t>(s.Own[j]);
      if (lambdas(k, l) < -1e-9)
      {
        // Left its cell: the star cell it lies deepest in (ties to the first).
        double best = -std::numeric_limits<double>::infinity();
        std::size_t kb = k;
        for (std::size_t c = 0; c < n; ++c)
        {
          double lc[4];
          const double m = lambdas(c, lc);
          if (m > best)
          {
            best = m;
            kb = c;
          }
        }
        k = kb;
        lambdas(k, l);
      }
      s.Tmp[j] = static_cast<std::int32_t>(k);
      const double* uu = &s.UU[4 * k];
      const double a = l[0] * uu[0] + l[1] * uu[1] + l[2] * uu[2] + l[3] * uu[3] - s.F[j];
      const double lv = l[s.Loc[k]];
      sll += lv * lv;
      sla += lv * a;
      saa += a * a;
    }
    const double pv = this->Mu > 0.0 && this->Ctl.Prior
      ? this->Ctl.Prior(p)
      : std::numeric_limits<double>::quiet_NaN();
    if (std::isfinite(pv))
    {
      const double den = sll + this->Mu;
      const double num = this->Mu * pv - sla;
      uStar = num / den;
      err = saa + this->Mu * pv * pv - num * num / den;
    }
    else if (sll > 0.0)
    {
      uStar = -sla / sll;
      err = saa - sla * sla / sll;
    }
    else
    {
      uStar = this->U[v];
      err = saa;
    }
    return true;
  }

  /// Pattern search for vertex v; returns the accepted drop of the star error.
  double Visit(std::int64_t v, int freeAxes, Star& s, std::int64_t& evals, std::int64_t& moves)
  {
    this->Load(v, s);
    if (s.Ids.empty())
    {
      return 0.0;
    }
    double p[3] = { this->Mesh.X[3 * v], this->Mesh.X[3 * v + 1], this->Mesh.X[3 * v + 2] };
    double e0 = 0.0, u0 = 0.0;
    if (!this->Evaluate(v, p, s, e0, u0))
    {
      return 0.0;
    }
    ++evals;
    s.Own.swap(s.Tmp);
    const double eStart = e0;
    if (!(e0 > 1e-12 * static_cast<double>(s.Ids.size())))
    {
      return 0.0;
    }
    // Step: a quarter of the shortest incident edge.
    double hmin = std::numeric_limits<double>::max();
    for (std::size_t k = 0; k < s.Cells.size(); ++k)
    {
      for (int i = 0; i < 4; ++i)
      {
        if (i == s.Loc[k])
        {
          continue;
        }
        const double* w =
          &this->Mesh.X[3 * static_cast<std::size_t>(this->Mesh.Tets[4 * s.Cells[k] + i])];
        const double d2 =
          (w[0] - p[0]) * (w[0] - p[0]) + (w[1] - p[1]) * (w[1] - p[1]) + (w[2] - p[2]) * (w[2] - p[2]);
        hmin = std::min(hmin, d2);
      }
    }
    double h = 0.25 * std::sqrt(hmin);
    double best = e0, bestU = u0;
    bool moved = false;
    for (int stage = 0; stage < 3; ++stage, h *= 0.5)
    {
      for (int step = 0; step < 2; ++step)
      {
        double cand[3], bc[3] = { p[0], p[1], p[2] };
        double be = best, bu = bestU;
        for (int a = 0; a < 3; ++a)
        {
          if (!(freeAxes & (1 << a)))
          {
            continue;
          }
          for (int sg = -1; sg <= 1; sg += 2)
          {
            cand[0] = p[0];
            cand[1] = p[1];
            cand[2] = p[2];
            cand[a] += sg * h;
            double e, uc;
            ++evals;
            if (this->Evaluate(v, cand, s, e, uc) && e < be)
            {
              be = e;
              bu = uc;
              bc[0] = cand[0];
              bc[1] = cand[1];
              bc[2] = cand[2];
            }
          }
        }
        if (!(be < best * (1.0 - 1e-6)))
        {
          break;
        }
        best = be;
        bestU = bu;
        p[0] = bc[0];
        p[1] = bc[1];
        p[2] = bc[2];
        moved = true;
        double e, uc;
        this->Evaluate(v, p, s, e, uc); // the voxels' cells at the new position
        ++evals;
        s.Own.swap(s.Tmp);
      }
    }
    if (!moved)
    {
      return 0.0;
    }
    ++moves;
    for (int a = 0; a < 3; ++a)
    {
      this->Mesh.X[3 * v + a] = p[a];
    }
    this->U[v] = bestU;
    for (std::int32_t t : s.Cells)
    {
      this->CellVox[t].clear();
    }
    for (std::size_t j = 0; j < s.Ids.size(); ++j)
    {
      this->CellVox[s.Cells[s.Own[j]]].push_back(s.Ids[j]);
    }
    return eStart - best;
  }
};
} // namespace

RelocationStats RelocateVertices(LeafMesh& mesh,
  VoxelSet& vox,
  std::vector<double>& u,
  const SystemArray& em,
  const RelocationControl& ctl,
  const ParallelFor& pf)
{
  RelocationStats stats;
  const std::int64_t nt = mesh.NumberOfTets();
  const std::int64_t nv = static_cast<std::int64_t>(mesh.X.size() / 3);
  Context cx(mesh, vox, u, ctl);

  // Vertex -> cells, in cell order.
  cx.VtStart.assign(nv + 1, 0);
  for (std::int64_t i = 0; i < 4 * nt; ++i)
  {
    ++cx.VtStart[mesh.Tets[i] + 1];
  }
  for (std::int64_t v = 0; v < nv; ++v)
  {
    cx.VtStart[v + 1] += cx.VtStart[v];
  }
  cx.VtList.resize(4 * nt);
  {
    std::vector<std::int64_t> fill(cx.VtStart.begin(), cx.VtStart.end() - 1);
    for (std::int64_t i = 0; i < 4 * nt; ++i)
    {
      cx.VtList[fill[mesh.Tets[i]]++] = static_cast<std::int32_t>(i);
    }
  }
  cx.CellVox.resize(nt);
  cx.Q0.resize(nt);
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        cx.CellVox[t].resize(mesh.End[t] - mesh.Begin[t]);
        for (std::uint32_t q = mesh.Begin[t]; q < mesh.End[t]; ++q)
        {
          cx.CellVox[t][q - mesh.Begin[t]] = q;
        }
        const double* P[4];
        for (int i = 0; i < 4; ++i)
        {
          P[i] = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t + i])];
        }
        cx.Q0[t] = MeanRatio(P);
      }
    });
  // The fit's regularisation weight (SolveL2: priorWeight * mean diagonal).
  if (ctl.Regularization > 0.0 && nv > 0)
  {
    const double diag = DeterministicSum(pf,
      nt,
      [&](std::int64_t t)
      { return em[10 * t] + em[10 * t + 4] + em[10 * t + 7] + em[10 * t + 9]; });
    const double meanDiag = diag / static_cast<double>(nv);
    cx.Mu = ctl.Regularization * (meanDiag > 0.0 ? meanDiag : 1.0);
  }

  // Free axes (box faces fix a coordinate) and a greedy colouring of the edge graph.
  std::vector<int> freeAxes(nv, 0);
  std::vector<int> color(nv, -1);
  int ncolors = 0;
  {
    std::vector<char> used;
    for (std::int64_t v = 0; v < nv; ++v)
    {
      int fa = 0;
      for (int a = 0; a < 3; ++a)
      {
        const double x = mesh.X[3 * v + a];
        if (x > 0.0 && x < static_cast<double>(vox.Dims[a] - 1))
        {
          fa |= 1 << a;
        }
      }
      freeAxes[v] = fa;
      used.assign(static_cast<std::size_t>(ncolors) + 1, 0);
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        const std::int32_t t = cx.VtList[q] / 4;
        for (int i = 0; i < 4; ++i)
        {
          const int c = color[mesh.Tets[4 * t + i]];
          if (c >= 0)
          {
            used[c] = 1;
          }
        }
      }
      int c = 0;
      while (used[c])
      {
        ++c;
      }
      color[v] = c;
      ncolors = std::max(ncolors, c + 1);
    }
  }
  std::vector<std::vector<std::int32_t>> byColor(ncolors);
  for (std::int64_t v = 0; v < nv; ++v)
  {
    if (freeAxes[v])
    {
      byColor[color[v]].push_back(static_cast<std::int32_t>(v));
    }
  }

  std::vector<double> drop(nv, 0.0);
  std::vector<std::int64_t> evals(nv, 0), moves(nv, 0);
  for (int sweep = 0; sweep < ctl.Sweeps && !stats.Aborted; ++sweep)
  {
    for (int c = 0; c < ncolors; ++c)
    {
      if (ctl.Mon)
      {
        if (ctl.Mon->Aborted())
        {
          stats.Aborted = true;
          break;
        }
        ctl.Mon->Progress(ctl.Progress0 +
          (ctl.Progress1 - ctl.Progress0) * (sweep * ncolors + c) /
            (static_cast<double>(ctl.Sweeps) * ncolors));
      }
      const std::vector<std::int32_t>& list = byColor[c];
      RunFor(pf,
        static_cast<std::int64_t>(list.size()),
        8,
        [&](std::int64_t b, std::int64_t e)
        {
          thread_local Star s;
          for (std::int64_t i = b; i < e; ++i)
          {
            const std::int32_t v = list[i];
            drop[v] += cx.Visit(v, freeAxes[v], s, evals[v], moves[v]);
          }
        });
    }
  }
  for (std::int64_t v = 0; v < nv; ++v)
  {
    stats.StarSSEDrop += drop[v];
    stats.Evaluations += evals[v];
    stats.Moves += moves[v];
  }
  if (stats.Aborted)
  {
    return stats;
  }

  // Re-partition the voxels by the new cells and sum their moments.
  std::vector<std::uint32_t> begin(nt), end(nt);
  std::uint32_t at = 0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    begin[t] = at;
    at += static_cast<std::uint32_t>(cx.CellVox[t].size());
    end[t] = at;
  }
  decltype(vox.Pos) pos(vox.Pos.size());
  decltype(vox.Val) val(vox.Val.size());
  mesh.Mom.assign(nt, Moments());
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        const double* p0 = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t])];
        Moments m;
        std::uint32_t q = begin[t];
        for (std::uint32_t id : cx.CellVox[t])
        {
          pos[q] = vox.Pos[id];
          val[q] = vox.Val[id];
          ++q;
          int x, y, z;
          vox.Decode(vox.Pos[id], x, y, z);
          const float f = vox.Val[id];
          m.Add(x - p0[0], y - p0[1], z - p0[2], f);
          m.FMin = std::min(m.FMin, f);
          m.FMax = std::max(m.FMax, f);
        }
        mesh.Mom[t] = m;
      }
    });
  vox.Pos.swap(pos);
  vox.Val.swap(val);
  mesh.Begin.swap(begin);
  mesh.End.swap(end);
  return stats;
}

} // namespace detail
} // namespace tetracast
