// cupflow_yeoh: the hyperelastic Newton loop's volume and wall terms, compiled.
//
// The interpreted template forms F, the Yeoh stress and its 45-component
// tangent at every quadrature point as FreeFEM arrays and lets varfs with 81
// coefficient fields (and the follower pressures' face integrals) assemble
// them.  This plugin does the same sums in C++, element by element and face by
// face, on the same P2 (or P2/P1) unknowns and the same rules (FreeFEM's qfV2,
// 4 points, in the volume; qf5pT, 7 points, on the walls), so it gives the
// template's numbers to rounding and needs none of the quadrature-point fields:
//
//   load "cupflow_yeoh"
//   yeohSetup(Th, el, xyz, wmap, pel, scale, mat);  // once per mesh
//   yeohWalls(Th, [channelLabel, chamberLabel]);    // the loaded walls
//   yeohWalls(Th, [channel, chamber, base]);        // and the base's faces, dry until wetted
//   yeohWalls(Th, [channel, chamber, base, slab]);  // and the soft slab's twin faces under them
//   yeohWet(w);                                     // base faces whose 3 vertices have w != 0 are
//                                                   // chamber walls (the gas under a lifted lip);
//                                                   // their area
//   yeohContact([kn, kt, mu, slip]);                // the base on the rigid plane z = 0, or on its
//                                                   // slab twins (penalty)
//   yeohContactUpdate(u[]);                         // the contact's active set from the gaps (changes)
//   yeohContactForcesOnly(0);                       // of those, the slipping points' pn* updates
//   yeohContactCommit(u[]);                         // a converged step: the friction's anchors
//   yeohContactKeep(0 or 1);                        // keep the contact's states, or put them back
//   yeohContactState(u[], out);                     // the contact's resultants and areas (11 values)
//   yeohMates(m);                                   // a split interface: each base unknown's slab twin
//   real minJ = yeohMinJ(u[]);                      // smallest det F at the quadrature points
//   yeohMinJAt(u[], out);                           // out = [that det F, x, y, z of its point]
//   yeohResidual(u[], R, [pin, dPc]);               // R += int P : grad v (+ int q (J - 1 - p/kappa))
//                                                   //      + pin int_channel m.v + dPc int_chamber m.v
//   yeohTangent(u[], K, [pin, dPc]);                // K += their tangent, in place
//   yeohChamber(u[], b, c);                         // Boyle's column and row (chamber walls)
//   real V = yeohVolume(u[], which);                // -int (z + u3) m3, channel (0) or chamber (1);
//                                                   // 2: the chamber's -1/3 int (X + u).m (a check)
//   yeohState(u[], out);                            // F and P at element 0, point 0 (18 values)
//
// and the tangent kept here and factorised with sequential MUMPS (cupflow_mumps.hpp), so the
// matrix exists once, with no FreeFEM matrix and no solver's copy of it:
//
//   yeohSolver(mask, lparams, [tgv, sym, verbosity]); // once: Dirichlet mask, cupflow_mumps's lparams
//   yeohFix(mask);                                    // a new Dirichlet mask (contact's active set)
//   yeohAssemble(u[], [pin, dPc]);                    // the tangent at u, tgv on the masked diagonal
//   yeohFactor(u[]);                                  // 0, or 1 after a failed factorisation
//   yeohSolve(b, x);                                  // x = K^-1 b (NaN after a failure)
//   yeohFactorDouble(u[]);                            // the same in double whatever the controls
//   yeohPrecon(b, x);                                 // x = M^-1 b, the last factors, no refinement
//   yeohMul(x, y);                                    // y = K x
//   yeohFallbacks(0);                                 // single-precision stalls solved in double
//
// Setup data, built by the template: el holds each tetrahedron's 10 P2 degrees
// of freedom (fespace P2, Vs(k, i)); xyz their nodes' coordinates (x block,
// y block, z block); wmap the unknowns' numbers (component c of P2 dof d is
// unknown wmap[c * nP2 + d]); pel the pressure unknowns at the element's 4
// vertices (P2/P1; empty for P2); scale the moduli's factor per element; mat
// [C1, C2, C3, kappa, number of unknowns].  Which local dof is which node is
// found from the coordinates and checked against the mesh's vertices.
//
// Mechanics (docs/model.md section 4, the template's header): F = I + grad u,
// J = det F, c = cof F, t = c / J, I1 = F : F, a = J^(-2/3), d = a I1 - 3,
// W' = s (C1 + 2 C2 d + 3 C3 d^2), W'' = s (2 C2 + 6 C3 d), G = a (2 F - 2/3 I1 t),
// P = W' G + pv c with pv = kappa s (J - 1) (P2) or the P1 pressure (P2/P1), and
//   A_iJkL = W'' G_iJ G_kL + W' a [2 d_ik d_JL - 4/3 (F_iJ t_kL + t_iJ F_kL)
//            + 4/9 I1 t_iJ t_kL + 2/3 I1 t_iL t_kJ] + pv (c_iJ c_kL - c_iL c_kJ) / J
//            (+ kappa s c_iJ c_kL for P2).
//
// The matrix passed to yeohTangent (the FreeFEM-matrix path) holds the Dirichlet terms (a varf on the
// same unknowns, symmetric storage or not); the element and wall terms are
// added to it on a pattern built once, and the matrix keeps its storage kind
// (the lower triangle when symmetric, as FreeFEM's varfs store it).  Wrong
// sizes or a mesh that does not match the data stop the script (exit 1).

//ff-c++-LIBRARY-dep: mumps_seq blas libseq fc pthread
//ff-c++-cpp-dep:

#include <algorithm>
#include <array>
#include <climits>
#include <cmath>
#include <map>
#include <cstdlib>
#include <iostream>
#include <vector>
using namespace std;

#include "ff++.hpp"
#include "AFunction_ext.hpp"
#include "cupflow_mumps.hpp"

namespace {

const int kNodes = 10;    // P2 tetrahedron: 4 vertices, 6 edges
const int kEdge[6][2] = {{0, 1}, {0, 2}, {0, 3}, {1, 2}, {1, 3}, {2, 3}};
// FreeFEM's QuadratureFormular_Tet_2: point q has barycentric coordinate qa at vertex (q + 1) % 4
const double kQa = 0.58541019662496845446137605030968, kQb = 0.138196601125010515179541316563436;

void refuse(const char *why) { cupflow::refuse("cupflow_yeoh", why); }

struct Model {
  bool ready = false, mixed = false;
  bool blocked = false;        // every node's three components are consecutive unknowns
  long nt = 0, nU = 0;
  int nd = 30;                 // element unknowns: 30 (P2) or 34 (P2/P1)
  vector< int > dof;           // nt * nd unknowns: node n component c at 3 n + c, pressures at 30 + a
  vector< double > grad;       // nt * 12: grad lambda_a, a = 0..3
  vector< double > vol, scale;
  vector< double > xv;          // nt * 12: the vertices' coordinates (the cavities' volumes)
  double C1 = 0, C2 = 0, C3 = 0, kappa = 1;
  // the loaded walls: boundary triangles of the channel (0) and chamber (1) labels, and the
  // base's (dry, -1, until yeohWet makes them chamber walls)
  struct Face {
    int k, which;
    bool base;
    bool slab = false;   // the soft slab's face under the base (slab_contact), its partner's twin
    int partner = -1;    // on a split interface: the other side's face (index in faces)
    int v[3];            // the mesh's vertex numbers
    int fv[3];           // their local numbers in tetrahedron k
    int twin[3];         // a slab face: its vertex a is the twin of its partner's vertex twin[a]
    double lam[7][4];    // the face rule's points in the element's barycentric coordinates
    double N[3], area;   // outward unit normal (reference configuration), area
  };
  vector< Face > faces;
  bool walls = false;
  // tetrahedra whose unknowns a contact couples (a base face's and its slab twin's): the
  // pattern holds their cross terms
  vector< vector< int > > linked;
  // the volume pattern (rows' sorted columns; lower triangle when half), columns numbered from
  // colBase (1 for the tangent kept here: MUMPS reads them as they are)
  int patternHalf = -1, colBase = 0;
  vector< int > rowp, cols;
  // where each tetrahedron's entries sit in the pattern's values, so that an assembly scatters
  // without a search (blocked unknowns only): per element, per row a of its nd, the position of
  // each of its 10 node blocks (the first of three consecutive columns) and, P2/P1, of each of
  // its 4 pressures; -1 above the diagonal of a half pattern; empty where scatter searches.  A
  // search per block and row was about 40 % of a tangent's assembly.
  vector< int > slot;
};
Model model;

// The state at one quadrature point: F, stress P, and (with tangent) A.
struct Point {
  double F[3][3], c[3][3], t[3][3], G[3][3], P[3][3];
  double J, I1, a, w1, w2, pv;
};

inline double det3(const double m[3][3]) {
  return m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0]) +
         m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
}

// F = I + grad u from the element's unknowns ue and the shape gradients g.
void deformation(const double *ue, const double g[kNodes][3], double F[3][3]) {
  for (int i = 0; i < 3; ++i)
    for (int J = 0; J < 3; ++J) {
      double s = (i == J);
      for (int n = 0; n < kNodes; ++n) s += ue[3 * n + i] * g[n][J];
      F[i][J] = s;
    }
}

// c = cof F (c_iJ = d det F / d F_iJ).
void cofactor(const double F[3][3], double c[3][3]) {
  c[0][0] = F[1][1] * F[2][2] - F[1][2] * F[2][1];
  c[0][1] = F[1][2] * F[2][0] - F[1][0] * F[2][2];
  c[0][2] = F[1][0] * F[2][1] - F[1][1] * F[2][0];
  c[1][0] = F[0][2] * F[2][1] - F[0][1] * F[2][2];
  c[1][1] = F[0][0] * F[2][2] - F[0][2] * F[2][0];
  c[1][2] = F[0][1] * F[2][0] - F[0][0] * F[2][1];
  c[2][0] = F[0][1] * F[1][2] - F[0][2] * F[1][1];
  c[2][1] = F[0][2] * F[1][0] - F[0][0] * F[1][2];
  c[2][2] = F[0][0] * F[1][1] - F[0][1] * F[1][0];
}

// P2 shape function gradients (10 x 3) of element k at barycentric coordinates lam.
void shapeAt(long k, const double lam[4], double g[kNodes][3]) {
  const double *gl = &model.grad[12 * k];
  for (int a = 0; a < 4; ++a)
    for (int d = 0; d < 3; ++d) g[a][d] = (4. * lam[a] - 1.) * gl[3 * a + d];
  for (int e = 0; e < 6; ++e) {
    int a = kEdge[e][0], b = kEdge[e][1];
    for (int d = 0; d < 3; ++d) g[4 + e][d] = 4. * (lam[a] * gl[3 * b + d] + lam[b] * gl[3 * a + d]);
  }
}

// P2 shape function values at barycentric coordinates lam.
void valuesAt(const double lam[4], double phi[kNodes]) {
  for (int a = 0; a < 4; ++a) phi[a] = lam[a] * (2. * lam[a] - 1.);
  for (int e = 0; e < 6; ++e) phi[4 + e] = 4. * lam[kEdge[e][0]] * lam[kEdge[e][1]];
}

// Shape function gradients and barycentric values at quadrature point q of element k.
void shape(long k, int q, double g[kNodes][3], double lam[4]) {
  for (int a = 0; a < 4; ++a) lam[a] = kQb;
  lam[(q + 1) % 4] = kQa;
  shapeAt(k, lam, g);
}

// Kinematics and stress at a point from the element's unknowns ue (nd values).
void state(long k, const double *ue, const double g[kNodes][3], const double lam[4], Point &p) {
  deformation(ue, g, p.F);
  const double(*F)[3] = p.F;
  cofactor(p.F, p.c);
  p.J = F[0][0] * p.c[0][0] + F[0][1] * p.c[0][1] + F[0][2] * p.c[0][2];
  p.I1 = 0;
  for (int i = 0; i < 3; ++i)
    for (int J = 0; J < 3; ++J) {
      p.t[i][J] = p.c[i][J] / p.J;
      p.I1 += F[i][J] * F[i][J];
    }
  const double s = model.scale[k];
  p.a = pow(p.J, -2. / 3.);
  const double d = p.a * p.I1 - 3.;
  p.w1 = s * (model.C1 + 2. * model.C2 * d + 3. * model.C3 * d * d);
  p.w2 = s * (2. * model.C2 + 6. * model.C3 * d);
  if (model.mixed) {
    p.pv = 0;
    for (int a = 0; a < 4; ++a) p.pv += ue[30 + a] * lam[a];
  } else {
    p.pv = model.kappa * s * (p.J - 1.);
  }
  for (int i = 0; i < 3; ++i)
    for (int J = 0; J < 3; ++J) {
      p.G[i][J] = p.a * (2. * F[i][J] - 2. / 3. * p.I1 * p.t[i][J]);
      p.P[i][J] = p.w1 * p.G[i][J] + p.pv * p.c[i][J];
    }
}

// A_iJkL at a point, as A[3 i + J][3 k + L].
void tangentAt(long k, const Point &p, double A[9][9]) {
  const double wa = p.w1 * p.a, ipv = p.pv / p.J;
  const double cF = -4. / 3. * wa, ctt = 4. / 9. * wa * p.I1, ctx = 2. / 3. * wa * p.I1;
  const double cc = ipv + (model.mixed ? 0. : model.kappa * model.scale[k]);
  for (int i = 0; i < 3; ++i)
    for (int J = 0; J < 3; ++J)
      for (int kk = 0; kk < 3; ++kk)
        for (int L = 0; L < 3; ++L) {
          double v = p.w2 * p.G[i][J] * p.G[kk][L] + cF * (p.F[i][J] * p.t[kk][L] + p.t[i][J] * p.F[kk][L]) +
                     ctt * p.t[i][J] * p.t[kk][L] + ctx * p.t[i][L] * p.t[kk][J] + cc * p.c[i][J] * p.c[kk][L] -
                     ipv * p.c[i][L] * p.c[kk][J];
          if (i == kk && J == L) v += 2. * wa;
          A[3 * i + J][3 * kk + L] = v;
        }
}

inline double xVertex(long k, int a, int c) { return model.xv[12 * k + 3 * a + c]; }
inline double zVertex(long k, int a) { return xVertex(k, a, 2); }

void gather(long k, const KN< double > &u, double *ue) {
  const int *dk = &model.dof[model.nd * k];
  for (int m = 0; m < model.nd; ++m) ue[m] = u[dk[m]];
}

void resetDirect( );

void needReady(const KN< double > &u) {
  if (!model.ready) refuse("yeohSetup must come first.");
  if (u.N( ) != model.nU) refuse("the unknowns' array does not have the setup's size.");
}

// ---- setup ---------------------------------------------------------------------------
double yeohSetup(const Mesh3 *const &pTh, KN< long > *const &el, KN< double > *const &xyz, KN< double > *const &wmap,
                 KN< long > *const &pel, KN< double > *const &scale, KN< double > *const &mat) {
  const Mesh3 &Th = *pTh;
  const long nt = Th.nt;
  if (el->N( ) != kNodes * nt) refuse("el must hold 10 P2 dofs per tetrahedron.");
  if (xyz->N( ) % 3) refuse("xyz must hold 3 coordinates per P2 dof.");
  const long nP2 = xyz->N( ) / 3;
  if (wmap->N( ) != 3 * nP2) refuse("wmap must hold 3 unknowns per P2 dof.");
  if (scale->N( ) != nt) refuse("scale must hold one value per tetrahedron.");
  if (mat->N( ) != 5) refuse("mat must be [C1, C2, C3, kappa, unknowns].");
  const bool mixed = pel->N( ) > 0;
  if (mixed && pel->N( ) != 4 * nt) refuse("pel must hold 4 pressure unknowns per tetrahedron (or be empty).");
  Model m;
  m.mixed = mixed;
  m.nt = nt;
  m.nd = mixed ? 34 : 30;
  m.C1 = (*mat)[0];
  m.C2 = (*mat)[1];
  m.C3 = (*mat)[2];
  m.kappa = (*mat)[3];
  m.nU = lround((*mat)[4]);
  if (!(m.kappa > 0) || m.nU <= 0) refuse("kappa and the number of unknowns must be positive.");
  m.dof.resize(m.nd * nt);
  m.grad.resize(12 * nt);
  m.vol.resize(nt);
  m.xv.resize(12 * nt);
  m.scale.assign(&(*scale)[0], &(*scale)[0] + nt);
  for (long k = 0; k < nt; ++k) {
    const Mesh3::Element &K = Th[k];
    R3 P[4];
    for (int a = 0; a < 4; ++a) {
      P[a] = K[a];
      m.xv[12 * k + 3 * a] = P[a].x;
      m.xv[12 * k + 3 * a + 1] = P[a].y;
      m.xv[12 * k + 3 * a + 2] = P[a].z;
    }
    double h = 0;
    for (int e = 0; e < 6; ++e) h = max(h, (P[kEdge[e][1]] - P[kEdge[e][0]]).norme( ));
    const double tol = 1e-8 * h;
    // local P2 dof -> node (0..3 vertices, 4 + e edges)
    for (int i = 0; i < kNodes; ++i) {
      const long d = (*el)[kNodes * k + i];
      if (d < 0 || d >= nP2) refuse("a P2 dof number is out of range.");
      R3 X((*xyz)[d], (*xyz)[nP2 + d], (*xyz)[2 * nP2 + d]);
      int node = -1;
      for (int a = 0; a < 4 && node < 0; ++a)
        if ((X - P[a]).norme( ) < tol) node = a;
      for (int e = 0; e < 6 && node < 0; ++e)
        if ((X - (P[kEdge[e][0]] + P[kEdge[e][1]]) * 0.5).norme( ) < tol) node = 4 + e;
      if (node < 0) refuse("a P2 dof is neither a vertex nor an edge midpoint of its tetrahedron.");
      for (int c = 0; c < 3; ++c) {
        long w = lround((*wmap)[c * nP2 + d]);
        if (w < 0 || w >= m.nU) refuse("an unknown's number is out of range.");
        m.dof[m.nd * k + 3 * node + c] = int(w);
      }
    }
    if (mixed)
      for (int a = 0; a < 4; ++a) {
        long w = (*pel)[4 * k + a];
        if (w < 0 || w >= m.nU) refuse("a pressure unknown's number is out of range.");
        m.dof[m.nd * k + 30 + a] = int(w);
      }
    // grad lambda: rows of the inverse of [P1 - P0, P2 - P0, P3 - P0] (columns)
    double B[3][3];
    for (int a = 1; a < 4; ++a) {
      R3 E = P[a] - P[0];
      B[0][a - 1] = E.x;
      B[1][a - 1] = E.y;
      B[2][a - 1] = E.z;
    }
    const double dB = det3(B);
    if (!(fabs(dB) > 0)) refuse("a tetrahedron has zero volume.");
    double *gl = &m.grad[12 * k];
    // inverse by cofactors: inv[r][s] = cof[s][r] / det
    for (int r = 0; r < 3; ++r)
      for (int s = 0; s < 3; ++s) {
        int s1 = (s + 1) % 3, s2 = (s + 2) % 3, r1 = (r + 1) % 3, r2 = (r + 2) % 3;
        gl[3 * (r + 1) + s] = (B[s1][r1] * B[s2][r2] - B[s1][r2] * B[s2][r1]) / dB;
      }
    for (int s = 0; s < 3; ++s) gl[s] = -(gl[3 + s] + gl[6 + s] + gl[9 + s]);
    m.vol[k] = fabs(dB) / 6.;
  }
  m.blocked = true;
  for (long k = 0; k < nt && m.blocked; ++k)
    for (int n = 0; n < kNodes; ++n) {
      const int *d = &m.dof[m.nd * k + 3 * n];
      if (d[1] != d[0] + 1 || d[2] != d[0] + 2) m.blocked = false;
    }
  m.ready = true;
  model = m;
  resetDirect( );    // a kept tangent belonged to the previous mesh
  return double(nt);
}


// ---- the loaded walls (follower pressures, docs/model.md section 5) -----------------------
// On a wall the traction is -p c N dA0 (Nanson): the residual gains p int m.v with m = c N,
// the tangent p int dm.v with dm = (F (g_m x N)) x e_l for the trial function e_l phi_m
// (dc_iJ = eps_ikl eps_JMN F_kM dF_lN).  FreeFEM's 7-point degree-5 rule (qf5pT) integrates
// both exactly (degree 4).
// A split interface (the soft slab's contact meshes): each slab face is its base face's twin, on
// the twins of its vertices (at the same places).  Pair them, give the slab face's points the
// places of its twin's (the same rule point on both sides), and link the two tetrahedra.
void pairSlabFaces(const Mesh3 &Th) {
  typedef array< double, 3 > Place;
  map< Place, int > baseVertexAt;
  map< array< int, 3 >, int > baseFaceOf;
  auto place = [&](int v) {
    const R3 &P = Th(v);
    return Place{P.x, P.y, P.z};
  };
  auto key = [](int a, int b, int c) {
    array< int, 3 > t{a, b, c};
    sort(t.begin( ), t.end( ));
    return t;
  };
  for (size_t i = 0; i < model.faces.size( ); ++i) {
    const Model::Face &f = model.faces[i];
    if (!f.base) continue;
    for (int a = 0; a < 3; ++a) baseVertexAt[place(f.v[a])] = f.v[a];
    baseFaceOf[key(f.v[0], f.v[1], f.v[2])] = int(i);
  }
  long nSlab = 0, nBase = long(baseFaceOf.size( ));
  for (size_t i = 0; i < model.faces.size( ); ++i) {
    Model::Face &s = model.faces[i];
    if (!s.slab) continue;
    ++nSlab;
    int tw[3];
    for (int a = 0; a < 3; ++a) {
      auto it = baseVertexAt.find(place(s.v[a]));
      if (it == baseVertexAt.end( )) refuse("a slab contact face has a vertex where no base face has one.");
      tw[a] = it->second;
    }
    auto it = baseFaceOf.find(key(tw[0], tw[1], tw[2]));
    if (it == baseFaceOf.end( )) refuse("a slab contact face is no base face's twin.");
    Model::Face &b = model.faces[it->second];
    if (b.partner >= 0) refuse("two slab contact faces are twins of one base face.");
    b.partner = int(i);
    s.partner = it->second;
    for (int a = 0; a < 3; ++a)
      for (int c = 0; c < 3; ++c)
        if (b.v[c] == tw[a]) s.twin[a] = c;
    for (int q = 0; q < 7; ++q) {
      for (int a = 0; a < 4; ++a) s.lam[q][a] = 0.;
      for (int a = 0; a < 3; ++a) s.lam[q][s.fv[a]] = b.lam[q][b.fv[s.twin[a]]];
    }
    model.linked[b.k].push_back(s.k);
    model.linked[s.k].push_back(b.k);
  }
  if (nSlab && nSlab != nBase) refuse("the slab's contact faces and the base's faces do not pair one to one.");
  for (auto &l : model.linked) {
    sort(l.begin( ), l.end( ));
    l.erase(unique(l.begin( ), l.end( )), l.end( ));
  }
}

double yeohWalls(const Mesh3 *const &pTh, KN< long > *const &labels) {
  if (!model.ready) refuse("yeohSetup must come first.");
  if (labels->N( ) < 2 || labels->N( ) > 4)
    refuse("yeohWalls takes [channel label, chamber label(, base label(, slab contact label))].");
  const long baseLabel = labels->N( ) >= 3 ? (*labels)[2] : -1000000;
  const long slabLabel = labels->N( ) == 4 ? (*labels)[3] : -1000000;
  const Mesh3 &Th = *pTh;
  if (Th.nt != model.nt) refuse("the mesh is not the setup's.");
  const GQuadratureFormular< R2 > &qf = QuadratureFormular_T_5;
  if (qf.n != 7) refuse("internal: the face rule does not have 7 points.");
  model.faces.clear( );
  for (int b = 0; b < Th.nbe; ++b) {
    const long lab = Th.be(b).lab;
    const int which = lab == (*labels)[0] ? 0 : lab == (*labels)[1] ? 1 : -1;
    const bool isBase = which < 0 && lab == baseLabel;
    const bool isSlab = which < 0 && lab == slabLabel;
    if (which < 0 && !isBase && !isSlab) continue;
    int ie;
    const int k = Th.BoundaryElement(b, ie);
    Model::Face f;
    f.k = k;
    f.which = which;
    f.base = isBase;
    f.slab = isSlab;
    int *fv = f.fv, n = 0;
    for (int a = 0; a < 4; ++a)
      if (a != ie) fv[n++] = a;
    const Mesh3::Element &K = Th[k];
    for (int a = 0; a < 3; ++a) f.v[a] = int(Th(K[fv[a]]));
    const R3 A = K[fv[0]], B = K[fv[1]], C = K[fv[2]], O = K[ie];
    R3 nn = (B - A) ^ (C - A);
    const double len = nn.norme( );
    if (!(len > 0)) refuse("a loaded wall triangle has zero area.");
    if ((nn, (A - O)) < 0) nn = -nn;    // away from the opposite vertex: out of the body
    f.N[0] = nn.x / len;
    f.N[1] = nn.y / len;
    f.N[2] = nn.z / len;
    f.area = 0.5 * len;
    for (int q = 0; q < 7; ++q) {
      const double x = qf[q].x, y = qf[q].y;
      for (int a = 0; a < 4; ++a) f.lam[q][a] = 0.;
      f.lam[q][fv[0]] = 1. - x - y;
      f.lam[q][fv[1]] = x;
      f.lam[q][fv[2]] = y;
    }
    model.faces.push_back(f);
  }
  model.linked.assign(model.nt, vector< int >( ));
  if (slabLabel != -1000000) pairSlabFaces(Th);
  model.walls = true;
  return double(model.faces.size( ));
}

// Wet (chamber wall, 1) the base faces whose three vertices have a nonzero flag, dry (-1) the
// others; the wet faces' area (undeformed, mm^2).  The gas that enters a gap under a lifted lip loads its
// underside and counts in the chamber's volume (Boyle); the caller factorises again.
double yeohWet(KN< double > *const &flags) {
  if (!model.walls) refuse("yeohWalls must come before yeohWet.");
  const KN< double > &w = *flags;
  double wet = 0.;
  for (Model::Face &f : model.faces) {
    if (!f.base) continue;
    bool all = true;
    for (int a = 0; a < 3; ++a) {
      if (f.v[a] < 0 || f.v[a] >= w.N( )) refuse("yeohWet's flags must hold one value per mesh vertex.");
      if (w[f.v[a]] == 0.) all = false;
    }
    f.which = all ? 1 : -1;
    // the gas in the gap loads the slab's face under it too, and bounds it there
    if (f.partner >= 0) model.faces[f.partner].which = f.which;
    if (all) wet += f.area;
  }
  return wet;
}

const double *faceWeights( ) {
  static double w[7];
  const GQuadratureFormular< R2 > &qf = QuadratureFormular_T_5;
  for (int q = 0; q < 7; ++q) w[q] = qf[q].a;
  return w;
}

// F and m = cof(F) N at a face point; g, phi the shape gradients and values there.
void faceState(const Model::Face &f, int q, const double *ue, double g[kNodes][3], double phi[kNodes],
               double F[3][3], double m[3]) {
  shapeAt(f.k, f.lam[q], g);
  valuesAt(f.lam[q], phi);
  deformation(ue, g, F);
  double c[3][3];
  cofactor(F, c);
  for (int i = 0; i < 3; ++i) m[i] = c[i][0] * f.N[0] + c[i][1] * f.N[1] + c[i][2] * f.N[2];
}

// dm for the trial function e_l phi_n: dm[n][l][i]
void faceDm(const Model::Face &f, const double g[kNodes][3], const double F[3][3], double dm[kNodes][3][3]) {
  const double *N = f.N;
  for (int n = 0; n < kNodes; ++n) {
    const double w0 = g[n][1] * N[2] - g[n][2] * N[1], w1 = g[n][2] * N[0] - g[n][0] * N[2],
                 w2 = g[n][0] * N[1] - g[n][1] * N[0];
    double sv[3];
    for (int k = 0; k < 3; ++k) sv[k] = F[k][0] * w0 + F[k][1] * w1 + F[k][2] * w2;
    // s x e_l
    dm[n][0][0] = 0.;
    dm[n][0][1] = sv[2];
    dm[n][0][2] = -sv[1];
    dm[n][1][0] = -sv[2];
    dm[n][1][1] = 0.;
    dm[n][1][2] = sv[0];
    dm[n][2][0] = sv[1];
    dm[n][2][1] = -sv[0];
    dm[n][2][2] = 0.;
  }
}

void wallResidual(const KN< double > &u, KN< double > &R, const double p[2]) {
  const double *wq = faceWeights( );
  double ue[34], g[kNodes][3], phi[kNodes], F[3][3], m[3];
  for (const Model::Face &f : model.faces) {
    if (f.which < 0) continue;
    const double pw = p[f.which];
    if (pw == 0.) continue;
    gather(f.k, u, ue);
    const int *dk = &model.dof[model.nd * f.k];
    for (int q = 0; q < 7; ++q) {
      faceState(f, q, ue, g, phi, F, m);
      const double w = pw * wq[q] * f.area;
      for (int n = 0; n < kNodes; ++n)
        for (int i = 0; i < 3; ++i) R[dk[3 * n + i]] += w * m[i] * phi[n];
    }
  }
}

// the follower pressures' tangent into val (the pattern's values)
void wallTangent(const KN< double > &u, vector< double > &val, int half, const double p[2]);

// the chamber's column b = int m.v and row c = -int (v3 m3 + (z + u3) dm3(v)) (Boyle's coupling)
double yeohChamber(KN< double > *const &pu, KN< double > *const &pb, KN< double > *const &pc) {
  const KN< double > &u = *pu;
  needReady(u);
  if (!model.walls) refuse("yeohWalls must come before yeohChamber.");
  if (pb->N( ) != model.nU || pc->N( ) != model.nU) refuse("yeohChamber's arrays must have the setup's size.");
  KN< double > &b = *pb, &c = *pc;
  b = 0.;
  c = 0.;
  const double *wq = faceWeights( );
  double ue[34], g[kNodes][3], phi[kNodes], F[3][3], m[3], dm[kNodes][3][3];
  for (const Model::Face &f : model.faces) {
    if (f.which != 1) continue;
    gather(f.k, u, ue);
    const int *dk = &model.dof[model.nd * f.k];
    for (int q = 0; q < 7; ++q) {
      faceState(f, q, ue, g, phi, F, m);
      faceDm(f, g, F, dm);
      double z = 0., u3 = 0.;
      for (int a = 0; a < 4; ++a) z += f.lam[q][a] * zVertex(f.k, a);
      for (int n = 0; n < kNodes; ++n) u3 += phi[n] * ue[3 * n + 2];
      const double w = wq[q] * f.area;
      for (int n = 0; n < kNodes; ++n)
        for (int i = 0; i < 3; ++i) {
          b[dk[3 * n + i]] += w * m[i] * phi[n];
          c[dk[3 * n + i]] -= w * ((i == 2 ? phi[n] * m[2] : 0.) + (z + u3) * dm[n][i][2]);
        }
    }
  }
  return 0.;
}

// -int (z + u3) m3 over the channel (which = 0) or the chamber (1)
// which 0: the channel, 1: the chamber, -int (z + u3) m3 (the z-form); 2: the chamber by the
// full form -1/3 int (X + u).m, equal to the z-form when its walls are closed (a check)
double yeohVolume(KN< double > *const &pu, const long &which) {
  const KN< double > &u = *pu;
  needReady(u);
  if (!model.walls) refuse("yeohWalls must come before yeohVolume.");
  if (which < 0 || which > 2) refuse("yeohVolume's wall is 0 (channel), 1 (chamber) or 2 (chamber, full form).");
  const bool full = which == 2;
  const double *wq = faceWeights( );
  double ue[34], g[kNodes][3], phi[kNodes], F[3][3], m[3], v = 0.;
  for (const Model::Face &f : model.faces) {
    if (f.which != (full ? 1 : which)) continue;
    gather(f.k, u, ue);
    for (int q = 0; q < 7; ++q) {
      faceState(f, q, ue, g, phi, F, m);
      double xu[3] = {0., 0., 0.};    // X + u at the point
      for (int c = full ? 0 : 2; c < 3; ++c) {
        for (int a = 0; a < 4; ++a) xu[c] += f.lam[q][a] * xVertex(f.k, a, c);
        for (int n = 0; n < kNodes; ++n) xu[c] += phi[n] * ue[3 * n + c];
      }
      const double flux = full ? (xu[0] * m[0] + xu[1] * m[1] + xu[2] * m[2]) / 3. : xu[2] * m[2];
      v -= wq[q] * f.area * flux;
    }
  }
  return v;
}

// ---- smallest det F ----------------------------------------------------------------
// The smallest det F over the quadrature points, NaN if any is NaN; at, when given, gets the
// undeformed position of its point (where a fold or a crease sits when the walk stops).
double minJ(const KN< double > &u, double at[3] = nullptr) {
  double mn = 1e300;
  long kMin = -1;
  double lamMin[4] = {0., 0., 0., 0.};
  double ue[34], g[kNodes][3], lam[4], F[3][3];
  for (long k = 0; k < model.nt; ++k) {
    gather(k, u, ue);
    for (int q = 0; q < 4; ++q) {
      shape(k, q, g, lam);
      deformation(ue, g, F);
      const double J = det3(F);
      if (std::isnan(J)) return nan("");
      if (J < mn) {
        mn = J;
        kMin = k;
        std::copy(lam, lam + 4, lamMin);
      }
    }
  }
  if (at && kMin >= 0) {
    for (int d = 0; d < 3; ++d) {
      at[d] = 0.;
      for (int a = 0; a < 4; ++a) at[d] += lamMin[a] * xVertex(kMin, a, d);
    }
  }
  return mn;
}

double yeohMinJ(KN< double > *const &u) {
  needReady(*u);
  return minJ(*u);
}

double yeohMinJAt(KN< double > *const &u, KN< double > *const &out) {
  needReady(*u);
  if (out->N( ) != 4) refuse("yeohMinJAt's output must hold 4 values.");
  double at[3] = {nan(""), nan(""), nan("")};
  (*out)[0] = minJ(*u, at);
  for (int d = 0; d < 3; ++d) (*out)[1 + d] = at[d];
  return (*out)[0];
}

// the base's contact with the plane (below): on, and its residual
bool contactOn( );
void contactResidual(const KN< double > &u, KN< double > &R);

// ---- residual ------------------------------------------------------------------------
double loadsOf(const KN< double > &loads, double p[2]) {
  if (loads.N( ) != 2) refuse("the wall loads must be [channel pressure, chamber pressure].");
  p[0] = loads[0];
  p[1] = loads[1];
  if ((p[0] != 0. || p[1] != 0.) && !model.walls) refuse("yeohWalls must come before loaded walls.");
  return 0.;
}

double yeohResidual(KN< double > *const &pu, KN< double > *const &pR, KN< double > *const &loads) {
  const KN< double > &u = *pu;
  KN< double > &R = *pR;
  needReady(u);
  if (R.N( ) != model.nU) refuse("the residual's array does not have the setup's size.");
  double pw[2];
  loadsOf(*loads, pw);
  double ue[34], re[34], g[kNodes][3], lam[4];
  Point p;
  for (long k = 0; k < model.nt; ++k) {
    gather(k, u, ue);
    fill(re, re + model.nd, 0.);
    const double w = 0.25 * model.vol[k];
    for (int q = 0; q < 4; ++q) {
      shape(k, q, g, lam);
      state(k, ue, g, lam, p);
      for (int n = 0; n < kNodes; ++n)
        for (int i = 0; i < 3; ++i)
          re[3 * n + i] += w * (p.P[i][0] * g[n][0] + p.P[i][1] * g[n][1] + p.P[i][2] * g[n][2]);
      if (model.mixed) {
        const double h = p.J - 1. - p.pv / (model.kappa * model.scale[k]);
        for (int a = 0; a < 4; ++a) re[30 + a] += w * lam[a] * h;
      }
    }
    const int *dk = &model.dof[model.nd * k];
    for (int m = 0; m < model.nd; ++m) R[dk[m]] += re[m];
  }
  wallResidual(u, R, pw);
  if (contactOn( )) contactResidual(u, R);
  return 0.;
}

// ---- tangent -------------------------------------------------------------------------
inline long where(int r, int c) {
  const int *b = &model.cols[model.rowp[r]], *e = &model.cols[model.rowp[r + 1]];
  const int cb = c + model.colBase;
  const int *f = lower_bound(b, e, cb);
  if (f == e || *f != cb) return -1;
  return long(f - &model.cols[0]);
}

inline long whereOrStop(int r, int c) {
  const long at = where(r, c);
  if (at < 0) refuse("internal: an element entry is outside the pattern.");
  return at;
}

// the slots a row of tetrahedron k has in model.slot: its 10 node blocks and, P2/P1, its 4 pressures
inline int slotsPerRow( ) { return kNodes + (model.mixed ? 4 : 0); }

// model.slot for the pattern just built (nothing when the unknowns are not blocked, or the
// values' positions do not fit an int: scatter then searches)
void buildSlots( ) {
  model.slot.clear( );
  model.slot.shrink_to_fit( );
  if (!model.blocked || model.cols.size( ) >= size_t(INT_MAX)) return;
  const int nd = model.nd, nb = slotsPerRow( );
  model.slot.assign(size_t(model.nt) * nd * nb, -1);
  for (long k = 0; k < model.nt; ++k) {
    const int *dk = &model.dof[nd * k];
    int *sk = &model.slot[size_t(k) * nd * nb];
    for (int a = 0; a < nd; ++a)
      for (int j = 0; j < nb; ++j) {
        const int c = dk[j < kNodes ? 3 * j : 30 + j - kNodes];
        if (!(model.patternHalf && c > dk[a])) sk[a * nb + j] = int(whereOrStop(dk[a], c));
      }
  }
}

void buildPattern(int half, int base) {
  const long nU = model.nU, nt = model.nt;
  const int nd = model.nd;
  // unknown -> elements
  vector< int > cnt(nU + 1, 0);
  for (long k = 0; k < nt; ++k)
    for (int m = 0; m < nd; ++m) cnt[model.dof[nd * k + m] + 1]++;
  for (long r = 0; r < nU; ++r) cnt[r + 1] += cnt[r];
  vector< int > elOf(cnt[nU]), pos(cnt.begin( ), cnt.end( ) - 1);
  for (long k = 0; k < nt; ++k)
    for (int m = 0; m < nd; ++m) elOf[pos[model.dof[nd * k + m]]++] = int(k);
  vector< int > mark(nU, -1), row;
  model.rowp.assign(nU + 1, 0);
  model.cols.clear( );
  for (long r = 0; r < nU; ++r) {
    row.clear( );
    auto take = [&](int k) {
      const int *dk = &model.dof[nd * k];
      for (int m = 0; m < nd; ++m) {
        int c = dk[m];
        if ((half && c > r) || mark[c] == r) continue;
        mark[c] = int(r);
        row.push_back(c);
      }
    };
    for (int e = cnt[r]; e < cnt[r + 1]; ++e) {
      take(elOf[e]);
      if (!model.linked.empty( ))
        for (int k : model.linked[elOf[e]]) take(k);
    }
    if (mark[r] != r) row.push_back(int(r));    // a diagonal in every row (an unknown on no element)
    sort(row.begin( ), row.end( ));
    for (int c : row) model.cols.push_back(c + base);
    model.rowp[r + 1] = int(model.cols.size( ));
  }
  model.cols.shrink_to_fit( );
  model.patternHalf = half;
  model.colBase = base;
  buildSlots( );
}

// Add an element matrix ke (n x n local, row stride ld) at unknowns dk into the pattern's values.
// When a node's three components are consecutive unknowns (FreeFEM numbers [P2, P2, P2] node by
// node), one search finds the three columns of a node block; a tetrahedron's slots (its rows of
// model.slot) give the places without a search.
void scatter(const int *dk, int n, const double *ke, int ld, int half, vector< double > &val, int nodeUnknowns = 30,
             const int *slots = nullptr) {
  const int nb = slotsPerRow( );
  for (int a = 0; a < n; ++a) {
    const int r = dk[a];
    const double *row = ke + ld * a;
    for (int b = 0; b < n;) {
      const int c = dk[b];
      const bool block = model.blocked && b < nodeUnknowns && b % 3 == 0;
      const bool kept = !(half && c > r);
      const long at = !kept ? -1 : slots ? slots[a * nb + (block ? b / 3 : kNodes + b - 30)] : whereOrStop(r, c);
      if (block) {
        if (kept) {
          if (!half || c + 2 <= r) {
            val[at] += row[b];
            val[at + 1] += row[b + 1];
            val[at + 2] += row[b + 2];
          } else {
            for (int kk = 0; kk < 3; ++kk)
              if (c + kk <= r) val[at + kk] += row[b + kk];
          }
        }
        b += 3;
      } else {
        if (kept) val[at] += row[b];
        ++b;
      }
    }
  }
}

void wallTangent(const KN< double > &u, vector< double > &val, int half, const double p[2]) {
  const double *wq = faceWeights( );
  double ue[34], g[kNodes][3], phi[kNodes], F[3][3], m[3], dm[kNodes][3][3], ke[30][30];
  for (const Model::Face &f : model.faces) {
    if (f.which < 0) continue;
    const double pw = p[f.which];
    if (pw == 0.) continue;
    gather(f.k, u, ue);
    for (int a = 0; a < 30; ++a)
      for (int b = 0; b < 30; ++b) ke[a][b] = 0.;
    for (int q = 0; q < 7; ++q) {
      faceState(f, q, ue, g, phi, F, m);
      faceDm(f, g, F, dm);
      const double w = pw * wq[q] * f.area;
      for (int n = 0; n < kNodes; ++n)
        for (int i = 0; i < 3; ++i)
          for (int mm = 0; mm < kNodes; ++mm)
            for (int l = 0; l < 3; ++l) ke[3 * n + i][3 * mm + l] += w * phi[n] * dm[mm][l][i];
    }
    scatter(&model.dof[model.nd * f.k], 30, &ke[0][0], 30, half, val);
  }
}

// ---- contact of the base with the rigid plane z = 0 -------------------------------------
// Penalty contact at the base faces' 7 points (the stiffnesses kn and kt are factors of E / h,
// E = 6 C1 the body's small-strain Young's modulus, h the base faces' mean square root of area:
// the penalty scales with the mesh, and is one number on the whole base, so a uniform pressure
// stays uniform), each point in one of three states, frozen while
// Newton solves (so that Newton's problem is smooth) and updated by yeohContactUpdate between
// solves (the active set):
//   open (0): no force;
//   sticking (1): the plane pushes with pn = kn (-g), g = z + u3 the gap, and holds the point
//     by a tangential spring kt to its anchor;
//   slipping (2): pn as sticking, and a tangential force mu pn* along the direction the
//     spring's force had when the point started to slip (Coulomb), pn* the point's normal
//     pressure at the last update.  Frozen, the friction is a fixed force while Newton solves:
//     mu max(pn, 0) itself has a kink at the gap's zero, where the slipping points at the edge
//     of the touching ring sit, and Newton stalls on it (design1 at 2 mm, 16 kPa); the updates
//     bring pn* to pn (the outer loop of Panagiotopoulos' alternating normal and tangential
//     problems), and the tangent stays symmetric.
// A point at rest on the plane starts sticking (a base resting on the plane is held from the
// first iteration).  yeohContactUpdate opens a point whose gap is positive (it pulls on the
// plane), closes an open point below the plane, and, with slip on, lets a point whose spring
// force from its anchor exceeds mu pn slip along that force (and sticks it again below), and
// sets a slipping point's pn* to its pn where they differ by more than slipTol.  A
// point that changed flipLimit times since the last commit stays touching, though it never
// pulls on the plane (a point at the edge of a wet gap can cycle).  yeohContactCommit, at a
// converged step, moves the anchors (an open point's follows it, a slipping point's sits where
// its force leaves it) and resets the counts.  Forces are the plane's on the body.
struct Penalty {
  bool on = false;
  double kn = 0., kt = 0., mu = 0.;
  bool slip = false;
  int flipLimit = 3;
  double h = 1.;               // the base faces' mean square root of area (mm)
  vector< int > faces;         // indices of the base faces in model.faces
  vector< double > anchor;     // 2 per face point
  vector< double > dir;        // 2 per face point: a slipping point's force direction
  vector< double > pnSlip;     // per face point: a slipping point's frozen normal pressure pn*
  double slipTol = 0.01;       // pn* is updated where |pn - pn*| > slipTol (pn* + the mean pn)
  vector< char > state;        // per face point: 0 open, 1 sticking, 2 slipping
  vector< int > flips;
  // a slipping point's pn* moves at most pnLimit times a step: where its friction and its
  // pressure push each other hard (mu 10, the soft slab's lip), halfway updates can keep
  // overshooting, and the step then keeps the last pn*, within a few per cent of pn
  int pnLimit = 8;
  vector< int > pnMoves;
};
Penalty pen;
bool contactOn( ) { return pen.on; }

struct PenPoint {
  double g, u[3], pn, t[2], trial[2], kn, kt;
};

// The point's gap, displacement and (in its state) forces; trial: the spring's force.  On a
// split interface (f has a partner, the slab's face: ueP its tetrahedron's unknowns, phiP its
// shape values at the same place) the gap and the displacement are the base's relative to the
// slab's, which takes the opposite forces.
void penAt(const Model::Face &f, int q, const double *ue, const double *ueP, size_t idx, double phi[kNodes],
           double phiP[kNodes], PenPoint &pp) {
  valuesAt(f.lam[q], phi);
  double z = 0.;
  for (int a = 0; a < 4; ++a) z += f.lam[q][a] * zVertex(f.k, a);
  for (int c = 0; c < 3; ++c) {
    pp.u[c] = 0.;
    for (int n = 0; n < kNodes; ++n) pp.u[c] += phi[n] * ue[3 * n + c];
  }
  if (ueP) {
    valuesAt(model.faces[f.partner].lam[q], phiP);
    for (int c = 0; c < 3; ++c)
      for (int n = 0; n < kNodes; ++n) pp.u[c] -= phiP[n] * ueP[3 * n + c];
  }
  pp.g = z + pp.u[2];
  const double *an = &pen.anchor[2 * idx];
  pp.kn = pen.kn * 6. * model.C1 / pen.h;
  pp.kt = pen.kt * 6. * model.C1 / pen.h;
  pp.trial[0] = -pp.kt * (pp.u[0] - an[0]);
  pp.trial[1] = -pp.kt * (pp.u[1] - an[1]);
  const int st = pen.state[idx];
  pp.pn = st ? -pp.kn * pp.g : 0.;
  // a point kept touching after flipLimit changes never pulls on the plane (no glue)
  if (st && pp.pn < 0. && pen.flips[idx] >= pen.flipLimit) pp.pn = 0.;
  pp.t[0] = pp.t[1] = 0.;
  if (st == 1) {
    pp.t[0] = pp.trial[0];
    pp.t[1] = pp.trial[1];
  } else if (st == 2) {
    // the frozen pn* (>= 0: friction only where the plane pressed)
    const double pr = pen.pnSlip[idx];
    pp.t[0] = pen.mu * pr * pen.dir[2 * idx];
    pp.t[1] = pen.mu * pr * pen.dir[2 * idx + 1];
  }
}

double yeohContact(KN< double > *const &par) {
  if (!model.walls) refuse("yeohWalls (with the base's label) must come before yeohContact.");
  if (par->N( ) != 4) refuse("yeohContact takes [kn, kt, mu, slip].");
  pen.kn = (*par)[0];
  pen.kt = (*par)[1];
  pen.mu = (*par)[2];
  pen.slip = (*par)[3] != 0.;
  if (!(pen.kn > 0.) || !(pen.kt > 0.) || !(pen.mu >= 0.)) refuse("yeohContact needs kn > 0, kt > 0 and mu >= 0.");
  if (!pen.on) {
    pen.faces.clear( );
    double hs = 0.;
    for (size_t i = 0; i < model.faces.size( ); ++i)
      if (model.faces[i].base) {
        pen.faces.push_back(int(i));
        hs += sqrt(model.faces[i].area);
      }
    if (!pen.faces.empty( )) pen.h = hs / double(pen.faces.size( ));
    const size_t np = 7 * pen.faces.size( );
    pen.anchor.assign(2 * np, 0.);
    pen.dir.assign(2 * np, 0.);
    pen.pnSlip.assign(np, 0.);
    pen.state.assign(np, 1);
    pen.flips.assign(np, 0);
    pen.pnMoves.assign(np, 0);
    pen.on = true;
  }
  return double(pen.faces.size( ));
}

void needContact(const KN< double > &u) {
  needReady(u);
  if (!pen.on) refuse("yeohContact must come first.");
}

// Visit the base's points at u: visit(f, idx, w, phi, phiP, pp), w the point's weight (rule
// weight times the face's area), phiP the slab's shape values (a split interface; else unset);
// touchingOnly skips the open points.
template< class Visit >
void eachPoint(const KN< double > &u, bool touchingOnly, Visit visit) {
  const double *wq = faceWeights( );
  double ue[34], ueP[34], phi[kNodes], phiP[kNodes];
  PenPoint pp;
  for (size_t b = 0; b < pen.faces.size( ); ++b) {
    const Model::Face &f = model.faces[pen.faces[b]];
    gather(f.k, u, ue);
    if (f.partner >= 0) gather(model.faces[f.partner].k, u, ueP);
    for (int q = 0; q < 7; ++q) {
      const size_t idx = 7 * b + q;
      if (touchingOnly && !pen.state[idx]) continue;
      penAt(f, q, ue, f.partner >= 0 ? ueP : nullptr, idx, phi, phiP, pp);
      visit(f, idx, wq[q] * f.area, phi, phiP, pp);
    }
  }
}

void contactResidual(const KN< double > &u, KN< double > &R) {
  eachPoint(u, true, [&](const Model::Face &f, size_t, double w, const double *phi, const double *phiP,
                         const PenPoint &pp) {
    const int *dk = &model.dof[model.nd * f.k];
    const double fc[3] = {pp.t[0], pp.t[1], pp.pn};
    for (int n = 0; n < kNodes; ++n)
      for (int c = 0; c < 3; ++c) R[dk[3 * n + c]] -= w * fc[c] * phi[n];
    if (f.partner < 0) return;
    const int *dp = &model.dof[model.nd * model.faces[f.partner].k];
    for (int n = 0; n < kNodes; ++n)
      for (int c = 0; c < 3; ++c) R[dp[3 * n + c]] += w * fc[c] * phiP[n];
  });
}

// the contact's tangent: kn on the normal, kt on a sticking point's tangential components (a
// slipping point's friction is the fixed mu pn*: no term, and the tangent stays symmetric)
// On a split interface the point couples the base's 30 unknowns and the slab's 30: the shape
// values are phi on the base's and -phiP on the slab's (the relative displacement's).
void contactTangent(const KN< double > &u, vector< double > &val, int half) {
  const double *wq = faceWeights( );
  static double ke[60][60];
  double phi[2 * kNodes], ue[34], ueP[34];
  int dk[60];
  PenPoint pp;
  for (size_t b = 0; b < pen.faces.size( ); ++b) {
    const Model::Face &f = model.faces[pen.faces[b]];
    const bool split = f.partner >= 0;
    const int nn = split ? 2 * kNodes : kNodes, nu = 3 * nn;
    bool any = false;
    gather(f.k, u, ue);
    for (int a = 0; a < 30; ++a) dk[a] = model.dof[model.nd * f.k + a];
    if (split) {
      const int kp = model.faces[f.partner].k;
      gather(kp, u, ueP);
      for (int a = 0; a < 30; ++a) dk[30 + a] = model.dof[model.nd * kp + a];
    }
    for (int a = 0; a < nu; ++a)
      for (int c = 0; c < nu; ++c) ke[a][c] = 0.;
    for (int q = 0; q < 7; ++q) {
      const size_t idx = 7 * b + q;
      const int st = pen.state[idx];
      if (!st) continue;
      any = true;
      penAt(f, q, ue, split ? ueP : nullptr, idx, phi, phi + kNodes, pp);
      if (split)
        for (int n = kNodes; n < nn; ++n) phi[n] = -phi[n];
      // above the plane a kept-touching point carries nothing (penAt)
      const bool glueless = pp.g > 0. && pen.flips[idx] >= pen.flipLimit;
      const double w = wq[q] * f.area;
      const double kn = glueless ? 0. : pp.kn;
      const double kt = st == 1 ? pp.kt : 0.;
      for (int n = 0; n < nn; ++n)
        for (int m = 0; m < nn; ++m) {
          const double pm = w * phi[n] * phi[m];
          ke[3 * n + 0][3 * m + 0] += kt * pm;
          ke[3 * n + 1][3 * m + 1] += kt * pm;
          ke[3 * n + 2][3 * m + 2] += kn * pm;
        }
    }
    if (any) scatter(dk, nu, &ke[0][0], 60, half, val, nu);
  }
}

// the last yeohContactUpdate's changes that were a slipping point's pn* alone: they move a fixed
// force and leave the tangent as it was
long pnOnlyChanges = 0;

// the states from the converged state's gaps and forces; the number of points changed
double yeohContactUpdate(KN< double > *const &pu) {
  const KN< double > &u = *pu;
  needContact(u);
  long changed = 0;
  pnOnlyChanges = 0;
  // the scale of a change of pn*: the mean normal pressure of the pressing points
  double pSum = 0., wSum = 0.;
  eachPoint(u, true, [&](const Model::Face &, size_t, double w, const double *, const double *, const PenPoint &pp) {
    if (pp.pn > 0.) {
      pSum += w * pp.pn;
      wSum += w;
    }
  });
  const double pMean = wSum > 0. ? pSum / wSum : 0.;
  eachPoint(u, false, [&](const Model::Face &, size_t idx, double, const double *, const double *, const PenPoint &pp) {
    char &st = pen.state[idx];
    const bool locked = pen.flips[idx] >= pen.flipLimit;
    if (st && pp.g > 0. && !locked) {
      st = 0;
      ++pen.flips[idx];
      ++changed;
    } else if (!st && pp.g < 0.) {
      st = 1;
      pen.anchor[2 * idx] = pp.u[0];
      pen.anchor[2 * idx + 1] = pp.u[1];
      ++pen.flips[idx];
      ++changed;
    } else if (st && pen.slip) {
      // Coulomb's return: the spring's force from the anchor (the state at the last converged
      // step) slips where it exceeds mu pn, along itself; below, the point sticks
      const double tr = hypot(pp.trial[0], pp.trial[1]);
      if (st == 1 && tr > pen.mu * max(pp.pn, 0.) && tr > 0.) {
        // the direction is the step's: a slipping point keeps it until the step converges
        st = 2;
        pen.dir[2 * idx] = pp.trial[0] / tr;
        pen.dir[2 * idx + 1] = pp.trial[1] / tr;
        pen.pnSlip[idx] = max(pp.pn, 0.);
        ++changed;
      } else if (st == 2 && tr <= pen.mu * max(pp.pn, 0.) && pen.flips[idx] < pen.flipLimit) {
        st = 1;
        ++pen.flips[idx];
        ++changed;
      } else if (st == 2) {
        const double pn = max(pp.pn, 0.);
        // halfway: the full update can swing between two states where the lip's pressure and
        // its friction push each other (the pressure moves with the slip it lets)
        if (fabs(pn - pen.pnSlip[idx]) > pen.slipTol * (pen.pnSlip[idx] + pMean) && pen.pnMoves[idx] < pen.pnLimit) {
          ++pen.pnMoves[idx];
          pen.pnSlip[idx] += 0.5 * (pn - pen.pnSlip[idx]);
          ++changed;
          ++pnOnlyChanges;
        }
      }
    }
  });
  return double(changed);
}

double yeohContactForcesOnly(const long &) { return double(pnOnlyChanges); }

double yeohContactCommit(KN< double > *const &pu) {
  const KN< double > &u = *pu;
  needContact(u);
  eachPoint(u, false, [&](const Model::Face &, size_t idx, double, const double *, const double *, const PenPoint &pp) {
    double *a = &pen.anchor[2 * idx];
    if (pen.state[idx] == 0) {
      a[0] = pp.u[0];
      a[1] = pp.u[1];
    } else if (pen.state[idx] == 2) {
      // where its force leaves it; the next step decides afresh whether and where it slips
      a[0] = pp.u[0] + pp.t[0] / pp.kt;
      a[1] = pp.u[1] + pp.t[1] / pp.kt;
      pen.state[idx] = 1;
    }
    pen.flips[idx] = 0;
    pen.pnMoves[idx] = 0;
  });
  return 0.;
}

// the states and anchors kept and put back (a step that failed): which = 0 keep, 1 restore
vector< double > keptAnchor, keptDir, keptPnSlip;
vector< char > keptState;
double yeohContactKeep(const long &which) {
  if (!pen.on) refuse("yeohContact must come first.");
  if (which == 0) {
    keptAnchor = pen.anchor;
    keptDir = pen.dir;
    keptPnSlip = pen.pnSlip;
    keptState = pen.state;
  } else {
    if (keptState.size( ) != pen.state.size( )) refuse("yeohContactKeep(1) needs a yeohContactKeep(0) first.");
    pen.anchor = keptAnchor;
    pen.dir = keptDir;
    pen.pnSlip = keptPnSlip;
    pen.state = keptState;
  }
  fill(pen.flips.begin( ), pen.flips.end( ), 0);
  fill(pen.pnMoves.begin( ), pen.pnMoves.end( ), 0);
  return 0.;
}

// [normal force, tangential x, tangential y, touching area, slipping area, largest
// penetration, the number of touching points, of slipping points, the smallest and largest
// contact pressure at a touching point, the farthest a touching point has slid along the
// substrate since the start (mm; on the soft slab, relative to the slab's surface: the
// interface's twin faces stay paired only while this is small)] (undeformed areas)
double yeohContactState(KN< double > *const &pu, KN< double > *const &out) {
  const KN< double > &u = *pu;
  needContact(u);
  if (out->N( ) != 11) refuse("yeohContactState's output holds 11 values.");
  double r[11] = {0., 0., 0., 0., 0., 0., 0., 0., 1e300, -1e300, 0.};
  eachPoint(u, true, [&](const Model::Face &, size_t idx, double w, const double *, const double *, const PenPoint &pp) {
    r[0] += w * pp.pn;
    r[1] += w * pp.t[0];
    r[2] += w * pp.t[1];
    r[3] += w;
    if (pen.state[idx] == 2) r[4] += w;
    r[5] = max(r[5], -pp.g);
    r[6] += 1.;
    if (pen.state[idx] == 2) r[7] += 1.;
    r[8] = min(r[8], pp.pn);
    r[9] = max(r[9], pp.pn);
    r[10] = max(r[10], hypot(pp.u[0], pp.u[1]));
  });
  if (r[6] == 0.) r[8] = r[9] = 0.;
  for (int i = 0; i < 11; ++i) (*out)[i] = r[i];
  return r[0];
}

// On a split interface, each base node's unknowns' twins on the slab: out[i] the slab's unknown
// for the base's unknown i, -1 where i is no base node's; the number of base nodes paired.
double yeohMates(KN< double > *const &out) {
  if (!model.walls) refuse("yeohWalls must come before yeohMates.");
  if (out->N( ) != model.nU) refuse("yeohMates's output holds one value per unknown.");
  *out = -1.;
  long paired = 0;
  for (const Model::Face &b : model.faces) {
    if (!b.base || b.partner < 0) continue;
    const Model::Face &s = model.faces[b.partner];
    // a node of the face: a vertex (its local number) or an edge (4 + its index) of the tetrahedron
    auto localNode = [](const int fv[3], int i, int j) {
      if (i == j) return fv[i];
      const int a = min(fv[i], fv[j]), c = max(fv[i], fv[j]);
      for (int e = 0; e < 6; ++e)
        if (kEdge[e][0] == a && kEdge[e][1] == c) return 4 + e;
      return -1;
    };
    const int *at = s.twin;
    for (int i = 0; i < 3; ++i)
      for (int j = i; j < 3; ++j) {
        const int nb = localNode(b.fv, at[i], at[j]), ns = localNode(s.fv, i, j);
        const int *tw = &model.dof[model.nd * s.k + 3 * ns];
        const int *bw = &model.dof[model.nd * b.k + 3 * nb];
        if ((*out)[bw[0]] < 0.) ++paired;
        for (int c = 0; c < 3; ++c) (*out)[bw[c]] = tw[c];
      }
  }
  return double(paired);
}

// Add the volume and wall tangent at u into val (the pattern's values).
void assembleTangent(const KN< double > &u, const double pw[2], int half, vector< double > &val) {
  const int nd = model.nd;
  double ue[34], g[kNodes][3], lam[4], A[9][9], H[kNodes][9][3], ke[34][34];
  Point p;
  for (long k = 0; k < model.nt; ++k) {
    gather(k, u, ue);
    for (int a = 0; a < nd; ++a)
      for (int b = 0; b < nd; ++b) ke[a][b] = 0.;
    const double w = 0.25 * model.vol[k];
    for (int q = 0; q < 4; ++q) {
      shape(k, q, g, lam);
      state(k, ue, g, lam, p);
      tangentAt(k, p, A);
      // H[m][iJ][k] = sum_L A_iJkL g_mL
      for (int m = 0; m < kNodes; ++m)
        for (int iJ = 0; iJ < 9; ++iJ)
          for (int kk = 0; kk < 3; ++kk)
            H[m][iJ][kk] = A[iJ][3 * kk] * g[m][0] + A[iJ][3 * kk + 1] * g[m][1] + A[iJ][3 * kk + 2] * g[m][2];
      for (int n = 0; n < kNodes; ++n)
        for (int m = 0; m <= n; ++m)
          for (int i = 0; i < 3; ++i)
            for (int kk = 0; kk < 3; ++kk) {
              const double v =
                  g[n][0] * H[m][3 * i][kk] + g[n][1] * H[m][3 * i + 1][kk] + g[n][2] * H[m][3 * i + 2][kk];
              ke[3 * n + i][3 * m + kk] += w * v;
            }
      if (model.mixed) {
        const double ik = 1. / (model.kappa * model.scale[k]);
        for (int a = 0; a < 4; ++a) {
          for (int n = 0; n < kNodes; ++n)
            for (int i = 0; i < 3; ++i) {
              const double v = p.c[i][0] * g[n][0] + p.c[i][1] * g[n][1] + p.c[i][2] * g[n][2];
              ke[30 + a][3 * n + i] += w * lam[a] * v;
            }
          for (int b = 0; b < 4; ++b) ke[30 + a][30 + b] -= w * lam[a] * lam[b] * ik;
        }
      }
    }
    // the symmetric element matrix whole: node blocks above the diagonal, the pressure columns
    for (int n = 0; n < kNodes; ++n)
      for (int m = n + 1; m < kNodes; ++m)
        for (int i = 0; i < 3; ++i)
          for (int kk = 0; kk < 3; ++kk) ke[3 * n + i][3 * m + kk] = ke[3 * m + kk][3 * n + i];
    if (model.mixed)
      for (int a = 30; a < 34; ++a)
        for (int b = 0; b < 30; ++b) ke[b][a] = ke[a][b];
    const bool slotted = !model.slot.empty( ) && half == model.patternHalf;
    scatter(&model.dof[nd * k], nd, &ke[0][0], 34, half, val, 30,
            slotted ? &model.slot[size_t(k) * nd * slotsPerRow( )] : nullptr);
  }
  wallTangent(u, val, half, pw);
  if (pen.on) contactTangent(u, val, half);
}

double yeohTangent(KN< double > *const &pu, Matrice_Creuse< double > *const &pK, KN< double > *const &loads) {
  const KN< double > &u = *pu;
  needReady(u);
  double pw[2];
  loadsOf(*loads, pw);
  HashMatrix< int, double > *hm = pK->pHM( );
  if (!hm) refuse("the matrix must be assembled (a varf on the unknowns) before yeohTangent.");
  if (hm->n != model.nU || hm->m != model.nU) refuse("the matrix does not have the setup's size.");
  // the kept tangent's MUMPS instances point into the pattern: it must not be rebuilt under them
  if (model.colBase != 0) refuse("the tangent is kept by the plugin (yeohSolver): use yeohAssemble, not yeohTangent.");
  const int half = hm->half ? 1 : 0;
  for (const auto &l : model.linked)
    if (!l.empty( )) refuse("contact with the soft slab couples tetrahedra no varf does: keep the tangent in the plugin (yeohSolver).");
  if (model.patternHalf != half) buildPattern(half, 0);
  const long nnz = long(model.cols.size( ));
  vector< double > val(nnz, 0.);
  // the varf's terms (walls, Dirichlet diagonals)
  for (size_t q = 0; q < hm->nnz; ++q) {
    int r = hm->i[q], c = hm->j[q];
    if (half && c > r) swap(r, c);
    long at = where(r, c);
    if (at < 0) refuse("the matrix couples unknowns of no common tetrahedron.");
    val[at] += hm->aij[q];
  }
  assembleTangent(u, pw, half, val);
  hm->set(int(model.nU), int(model.nU), half, size_t(nnz), model.rowp.data( ), model.cols.data( ), val.data( ), 0, 1);
  // the entries are in row order with sorted columns: no sort before the solver's CSR form
  hm->state = HashMatrix< int, double >::sorted_ij;
  return 0.;
}

// ---- the tangent kept here, factorised by MUMPS ---------------------------------------
// The pattern (rows, 1-based columns), the values and MUMPS's factors are the only copies of
// the matrix (single precision adds a float copy of the values).  The pattern is the mesh's, so
// MUMPS analyses it once.  With single-precision factors ([-3, 1]) a solve whose refinement stalls (residual above
// 1e-8 |b|) factorises the same tangent in double and solves again: a stall costs time, never
// an answer.
const char *const kWho = "cupflow_yeoh";

struct Direct {
  bool ready = false;
  int half = 1;
  double tgv = 1e30;
  cupflow::Controls ctl;
  vector< int > fixed;    // unknowns with tgv on their diagonal
  vector< int > irn;      // each entry's 1-based row (model.cols holds the 1-based columns)
  vector< double > val;
  cupflow::Instance *d = nullptr;     // double factors
  cupflow::SInstance *s = nullptr;    // single factors
  bool useDouble = false;             // the current tangent's double factors are made
  bool failed = false;
  long fallbacks = 0;
  ~Direct( ) { release( ); }
  void release( ) {
    delete d;
    delete s;
    d = nullptr;
    s = nullptr;
  }
};
Direct direct;

void resetDirect( ) {
  direct.release( );
  direct.ready = false;
}

void needDirect(const KN< double > &u) {
  needReady(u);
  if (!direct.ready) refuse("yeohSolver must come before yeohAssemble, yeohFactor, yeohSolve and yeohMul.");
}

double yeohSolver(KN< double > *const &mask, KN< long > *const &lparams, KN< double > *const &opts) {
  if (!model.ready) refuse("yeohSetup must come first.");
  if (mask->N( ) != model.nU) refuse("the Dirichlet mask must hold one value per unknown.");
  if (opts->N( ) != 3) refuse("yeohSolver's options are [tgv, sym, verbosity].");
  direct.release( );
  direct.tgv = (*opts)[0];
  if (!(direct.tgv > 0)) refuse("tgv must be positive.");
  direct.half = (*opts)[1] != 0;
  const long nl = lparams->N( );
  direct.ctl = cupflow::Controls(nl ? &(*lparams)[0] : nullptr, nl, nullptr, 0, lround((*opts)[2]), kWho);
  direct.fixed.clear( );
  for (long i = 0; i < model.nU; ++i)
    if ((*mask)[i] != 0) direct.fixed.push_back(int(i));
  buildPattern(direct.half, 1);
  const long nnz = long(model.cols.size( ));
  direct.irn.resize(nnz);
  for (long r = 0; r < model.nU; ++r)
    for (int k = model.rowp[r]; k < model.rowp[r + 1]; ++k) direct.irn[k] = int(r + 1);
  direct.val.assign(nnz, 0.);
  direct.failed = false;
  direct.fallbacks = 0;
  direct.ready = true;
  return double(nnz);
}

// A new Dirichlet mask on the same pattern (the contact's active set, a pull's mount): the
// analysis and the last factors stay, so the factors are those of the old mask's tangent until
// the next yeohFactor; the caller factorises before it solves with the new mask.
double yeohFix(KN< double > *const &mask) {
  if (!direct.ready) refuse("yeohSolver must come before yeohFix.");
  if (mask->N( ) != model.nU) refuse("the Dirichlet mask must hold one value per unknown.");
  direct.fixed.clear( );
  for (long i = 0; i < model.nU; ++i)
    if ((*mask)[i] != 0) direct.fixed.push_back(int(i));
  return double(direct.fixed.size( ));
}

double yeohAssemble(KN< double > *const &pu, KN< double > *const &loads) {
  needDirect(*pu);
  double pw[2];
  loadsOf(*loads, pw);
  fill(direct.val.begin( ), direct.val.end( ), 0.);
  assembleTangent(*pu, pw, direct.half, direct.val);
  for (int i : direct.fixed) direct.val[whereOrStop(i, i)] += direct.tgv;
  return 0.;
}

template< class I >
I *instance(I *&in) {
  if (!in) {
    in = new I(direct.half ? direct.ctl.symmode : 0);
    in->pattern(int(model.nU), long(model.cols.size( )), direct.irn.data( ), model.cols.data( ));
  }
  return in;
}

// factorise the current values in double (the default, or a single-precision stall's fallback)
bool factorDouble( ) {
  cupflow::Instance *in = instance(direct.d);
  in->id.a = direct.val.data( );
  direct.useDouble = in->analyse(direct.ctl, kWho) && in->factor(direct.ctl, kWho, false);
  direct.failed = !direct.useDouble;
  return direct.useDouble;
}

double yeohFactor(KN< double > *const &pu) {
  needDirect(*pu);
  direct.failed = false;
  direct.useDouble = false;
  if (!direct.ctl.single) return factorDouble( ) ? 0. : 1.;
  cupflow::SInstance *in = instance(direct.s);
  in->af.assign(direct.val.begin( ), direct.val.end( ));
  in->id.a = in->af.data( );
  if (in->analyse(direct.ctl, kWho) && in->factor(direct.ctl, kWho, true)) {
    // a fallback's double factors are stale now: free them (a later fallback analyses again)
    delete direct.d;
    direct.d = nullptr;
    return 0.;
  }
  cout << kWho << ": the single-precision factorisation failed: factorising in double" << endl;
  direct.fallbacks++;
  return factorDouble( ) ? 0. : 1.;
}

// the current values factorised in double whatever the controls: a Krylov solve that fell short
// on a fresh single-precision factorisation (counted as a fallback); 0, or 1 after a failure
double yeohFactorDouble(KN< double > *const &pu) {
  needDirect(*pu);
  direct.failed = false;
  if (direct.ctl.single) direct.fallbacks++;
  return factorDouble( ) ? 0. : 1.;
}

// y = K x on the kept pattern (both triangles when half)
void multiply(const double *x, double *y) {
  const long n = model.nU;
  const int *cols = model.cols.data( );
  const double *val = direct.val.data( );
  for (long r = 0; r < n; ++r) y[r] = 0.;
  for (long r = 0; r < n; ++r) {
    double yr = 0.;
    const double xr = x[r];
    for (int k = model.rowp[r]; k < model.rowp[r + 1]; ++k) {
      const int c = cols[k] - 1;
      yr += val[k] * x[c];
      if (direct.half && c != r) y[c] += val[k] * xr;
    }
    y[r] += yr;
  }
}

double yeohSolve(KN< double > *const &pb, KN< double > *const &px) {
  const KN< double > &b = *pb;
  KN< double > &x = *px;
  needDirect(b);
  if (x.N( ) != model.nU) refuse("the solution's array does not have the setup's size.");
  const long n = model.nU;
  if (direct.failed) {
    cupflow::poison(&x[0], n);
    return 1.;
  }
  if (direct.ctl.single && !direct.useDouble) {
    if (cupflow::refined(*direct.s, int(n), multiply, &x[0], &b[0], false, direct.ctl, kWho)) return 0.;
    direct.fallbacks++;
    if (!factorDouble( )) {
      cupflow::poison(&x[0], n);
      return 1.;
    }
  }
  for (long i = 0; i < n; ++i) x[i] = b[i];
  if (!cupflow::solveDouble(*direct.d, &x[0], 1, false, kWho)) {
    direct.failed = true;
    cupflow::poison(&x[0], n);
    return 1.;
  }
  return 0.;
}

// x = M^-1 b with the last factorisation as it is (single or double, no refinement), whatever
// tangent yeohAssemble has put in the values since: the preconditioner of a Krylov solve with a
// newer tangent (MUMPS's solve reads only its factors)
double yeohPrecon(KN< double > *const &pb, KN< double > *const &px) {
  const KN< double > &b = *pb;
  KN< double > &x = *px;
  needDirect(b);
  if (x.N( ) != model.nU) refuse("the solution's array does not have the setup's size.");
  const long n = model.nU;
  const bool single = direct.ctl.single && !direct.useDouble;
  if (!(single ? static_cast< void * >(direct.s) : static_cast< void * >(direct.d)))
    refuse("yeohFactor must come before yeohPrecon.");
  bool ok = !direct.failed;
  if (ok && single)
    ok = cupflow::solveSingleOnce(*direct.s, int(n), &b[0], &x[0], kWho);
  else if (ok) {
    for (long i = 0; i < n; ++i) x[i] = b[i];
    ok = cupflow::solveDouble(*direct.d, &x[0], 1, false, kWho);
  }
  if (ok) return 0.;
  cupflow::poison(&x[0], n);
  return 1.;
}

double yeohMul(KN< double > *const &px, KN< double > *const &py) {
  needDirect(*px);
  if (py->N( ) != model.nU) refuse("the product's array does not have the setup's size.");
  multiply(&(*px)[0], &(*py)[0]);
  return 0.;
}

double yeohFallbacks(const long &) { return double(direct.fallbacks); }

// ---- one point's state (the template's stress check) ----------------------------------
double yeohState(KN< double > *const &pu, KN< double > *const &out) {
  needReady(*pu);
  if (out->N( ) != 18) refuse("yeohState's output must hold 18 values.");
  double ue[34], g[kNodes][3], lam[4];
  Point p;
  gather(0, *pu, ue);
  shape(0, 0, g, lam);
  state(0, ue, g, lam, p);
  for (int i = 0; i < 3; ++i)
    for (int J = 0; J < 3; ++J) {
      (*out)[3 * i + J] = p.F[i][J];
      (*out)[9 + 3 * i + J] = p.P[i][J];
    }
  return p.J;
}

}    // namespace

static void Load_Init( ) {
  Global.Add("yeohSetup", "(",
             new OneOperator7_< double, const Mesh3 *, KN< long > *, KN< double > *, KN< double > *, KN< long > *,
                                KN< double > *, KN< double > * >(yeohSetup));
  Global.Add("yeohMinJ", "(", new OneOperator1_< double, KN< double > * >(yeohMinJ));
  Global.Add("yeohMinJAt", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohMinJAt));
  Global.Add("yeohWalls", "(", new OneOperator2_< double, const Mesh3 *, KN< long > * >(yeohWalls));
  Global.Add("yeohWet", "(", new OneOperator1_< double, KN< double > * >(yeohWet));
  Global.Add("yeohContact", "(", new OneOperator1_< double, KN< double > * >(yeohContact));
  Global.Add("yeohContactCommit", "(", new OneOperator1_< double, KN< double > * >(yeohContactCommit));
  Global.Add("yeohContactState", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohContactState));
  Global.Add("yeohContactUpdate", "(", new OneOperator1_< double, KN< double > * >(yeohContactUpdate));
  Global.Add("yeohContactKeep", "(", new OneOperator1_< double, long >(yeohContactKeep));
  Global.Add("yeohMates", "(", new OneOperator1_< double, KN< double > * >(yeohMates));
  Global.Add("yeohContactForcesOnly", "(", new OneOperator1_< double, long >(yeohContactForcesOnly));
  Global.Add("yeohResidual", "(",
             new OneOperator3_< double, KN< double > *, KN< double > *, KN< double > * >(yeohResidual));
  Global.Add("yeohTangent", "(",
             new OneOperator3_< double, KN< double > *, Matrice_Creuse< double > *, KN< double > * >(yeohTangent));
  Global.Add("yeohChamber", "(",
             new OneOperator3_< double, KN< double > *, KN< double > *, KN< double > * >(yeohChamber));
  Global.Add("yeohVolume", "(", new OneOperator2_< double, KN< double > *, long >(yeohVolume));
  Global.Add("yeohState", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohState));
  Global.Add("yeohSolver", "(",
             new OneOperator3_< double, KN< double > *, KN< long > *, KN< double > * >(yeohSolver));
  Global.Add("yeohFix", "(", new OneOperator1_< double, KN< double > * >(yeohFix));
  Global.Add("yeohAssemble", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohAssemble));
  Global.Add("yeohFactor", "(", new OneOperator1_< double, KN< double > * >(yeohFactor));
  Global.Add("yeohSolve", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohSolve));
  Global.Add("yeohFactorDouble", "(", new OneOperator1_< double, KN< double > * >(yeohFactorDouble));
  Global.Add("yeohPrecon", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohPrecon));
  Global.Add("yeohMul", "(", new OneOperator2_< double, KN< double > *, KN< double > * >(yeohMul));
  Global.Add("yeohFallbacks", "(", new OneOperator1_< double, long >(yeohFallbacks));
}
LOADFUNC(Load_Init)
